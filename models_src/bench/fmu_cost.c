/* Cost harness for one FMU binary: loads NAME.so (dlopen), sets the parameters of a small text
 * file (in initialization mode: parameters and initial inputs), replays the input time series of a CSV (columns: time, then input names) at the
 * instance's communication interval and, after every fmi2DoStep, gets all outputs (Real,
 * Integer, Boolean), as the master does.  Count its instructions per call with callgrind
 * (README.md).  Optionally writes every Real output per step to a CSV (%.17g), so that two
 * builds can be compared bit for bit.  Not part of any FMU; never compiled into one. */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define MAX_VARS 1024
#define MAX_LINE 65536

enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING, T_ENUM, T_UNKNOWN };

typedef struct {
    char name[128];
    fmi2ValueReference vr;
    int type;
    int output;
} Var;

typedef struct {
    Var v[MAX_VARS];
    int n;
    char guid[128];
    char id[128];
} Description;

static void fmu_log(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String cat,
                    fmi2String msg, ...) {
    (void)env; (void)cat;
    if (status != fmi2OK) fprintf(stderr, "%s [%d]: %s\n", name, (int)status, msg);
}

static char *read_text(const char *path) {
    FILE *f = fopen(path, "rb");
    long n;
    char *s;
    if (!f) { perror(path); exit(2); }
    fseek(f, 0, SEEK_END); n = ftell(f); fseek(f, 0, SEEK_SET);
    s = calloc((size_t)n + 1, 1);
    if (!s || fread(s, 1, (size_t)n, f) != (size_t)n) { fprintf(stderr, "cannot read %s\n", path); exit(2); }
    fclose(f);
    return s;
}

/* attribute attr="..." of the element text [p, end) into out */
static int attribute(const char *p, const char *end, const char *attr, char *out, size_t size) {
    char key[64];
    const char *a;
    size_t len;
    snprintf(key, sizeof key, " %s=\"", attr);
    a = strstr(p, key);
    if (!a || a >= end) return 0;
    a += strlen(key);
    len = strcspn(a, "\"");
    if (len >= size) len = size - 1;
    memcpy(out, a, len);
    out[len] = 0;
    return 1;
}

static void parse_description(const char *xml, Description *d) {
    const char *p = xml, *e;
    char buf[128];
    e = strstr(xml, "<CoSimulation");
    d->guid[0] = d->id[0] = 0;
    attribute(xml, xml + strlen(xml), "guid", d->guid, sizeof d->guid);
    if (e) attribute(e, e + strlen(e), "modelIdentifier", d->id, sizeof d->id);
    d->n = 0;
    while ((p = strstr(p, "<ScalarVariable")) != NULL) {
        Var *v = &d->v[d->n];
        const char *close = strstr(p, "</ScalarVariable>"), *t;
        if (!close || d->n == MAX_VARS) break;
        e = strchr(p, '>');
        attribute(p, e, "name", v->name, sizeof v->name);
        attribute(p, e, "valueReference", buf, sizeof buf);
        v->vr = (fmi2ValueReference)strtoul(buf, NULL, 10);
        v->output = attribute(p, e, "causality", buf, sizeof buf) && strcmp(buf, "output") == 0;
        t = e + 1;
        while (*t == ' ' || *t == '\n' || *t == '\r' || *t == '\t') ++t;
        v->type = !strncmp(t, "<Real", 5) ? T_REAL : !strncmp(t, "<Integer", 8) ? T_INTEGER
                : !strncmp(t, "<Boolean", 8) ? T_BOOLEAN : !strncmp(t, "<String", 7) ? T_STRING
                : !strncmp(t, "<Enumeration", 12) ? T_ENUM : T_UNKNOWN;
        d->n++;
        p = close;
    }
}

static const Var *find_var(const Description *d, const char *name) {
    int i;
    for (i = 0; i < d->n; ++i)
        if (!strcmp(d->v[i].name, name)) return &d->v[i];
    fprintf(stderr, "no variable %s in the model description\n", name);
    exit(2);
}

static char *trim(char *s) {
    char *e;
    while (*s == ' ' || *s == '\t') ++s;
    e = s + strlen(s);
    while (e > s && (e[-1] == ' ' || e[-1] == '\t' || e[-1] == '\n' || e[-1] == '\r')) *--e = 0;
    return s;
}

#define SYM(name) fmi2##name##TYPE *name = (fmi2##name##TYPE *)dlsym(lib, "fmi2" #name); \
    if (!name) { fprintf(stderr, "missing fmi2" #name "\n"); return 2; }

int main(int argc, char **argv) {
    static Description d;
    static char line[MAX_LINE], row[MAX_LINE];
    fmi2CallbackFunctions cb = { fmu_log, calloc, free, NULL, NULL };
    const Var *in[MAX_VARS];
    fmi2ValueReference in_vr[MAX_VARS], out_vr[3][MAX_VARS];
    double in_val[MAX_VARS], out_real[MAX_VARS], h, t_first = 0.0, t_last = 0.0;
    fmi2Integer out_int[MAX_VARS];
    fmi2Boolean out_bool[MAX_VARS];
    int n_in = 0, n_out[3] = { 0, 0, 0 }, i;
    long steps = 0, max_steps;
    char *xml, *tok;
    void *lib;
    FILE *params, *csv, *out = NULL;
    fmi2Component c;
    if (argc < 6) {
        fprintf(stderr, "usage: %s NAME.so modelDescription.xml params.txt inputs.csv step [max_steps] "
                        "[outputs.csv]\n", argv[0]);
        return 2;
    }
    h = atof(argv[5]);
    max_steps = argc > 6 ? atol(argv[6]) : 0;
    xml = read_text(argv[2]);
    parse_description(xml, &d);
    for (i = 0; i < d.n; ++i) {
        const Var *v = &d.v[i];
        if (!v->output) continue;
        if (v->type == T_REAL) out_vr[0][n_out[0]++] = v->vr;
        else if (v->type == T_INTEGER || v->type == T_ENUM) out_vr[1][n_out[1]++] = v->vr;
        else if (v->type == T_BOOLEAN) out_vr[2][n_out[2]++] = v->vr;
    }
    lib = dlopen(argv[1], RTLD_NOW);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    {
        SYM(Instantiate) SYM(SetupExperiment) SYM(EnterInitializationMode) SYM(ExitInitializationMode)
        SYM(SetReal) SYM(SetInteger) SYM(SetBoolean) SYM(SetString) SYM(DoStep) SYM(FreeInstance)
        SYM(GetReal) SYM(GetInteger) SYM(GetBoolean) SYM(Terminate)
        c = Instantiate(d.id, fmi2CoSimulation, d.guid, "", &cb, fmi2False, fmi2False);
        if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 1; }
        csv = fopen(argv[4], "r");
        if (!csv || !fgets(line, sizeof line, csv)) { fprintf(stderr, "cannot read %s\n", argv[4]); return 2; }
        /* header: time, then the input names */
        tok = strtok(trim(line), ",");
        for (tok = strtok(NULL, ","); tok; tok = strtok(NULL, ",")) {
            in[n_in] = find_var(&d, trim(tok));
            in_vr[n_in] = in[n_in]->vr;
            n_in++;
        }
        /* the first row gives the start time */
        if (!fgets(row, sizeof row, csv)) { fprintf(stderr, "%s has no rows\n", argv[4]); return 2; }
        t_first = atof(row);
        if (SetupExperiment(c, fmi2False, 0.0, t_first, fmi2False, 0.0) > fmi2Warning) return 1;
        if (EnterInitializationMode(c) > fmi2Warning) return 1;
        params = fopen(argv[3], "r");
        if (!params) { perror(argv[3]); return 2; }
        while (fgets(line, sizeof line, params)) {
            char *eq = strchr(line, '='), *name, *value;
            const Var *v;
            fmi2Status s = fmi2OK;
            if (line[0] == '#' || !eq) continue;
            *eq = 0;
            name = trim(line);
            value = trim(eq + 1);
            v = find_var(&d, name);
            if (v->type == T_REAL) { double x = atof(value); s = SetReal(c, &v->vr, 1, &x); }
            else if (v->type == T_INTEGER || v->type == T_ENUM) { fmi2Integer x = atoi(value); s = SetInteger(c, &v->vr, 1, &x); }
            else if (v->type == T_BOOLEAN) {
                fmi2Boolean x = !strcmp(value, "true") || !strcmp(value, "1");
                s = SetBoolean(c, &v->vr, 1, &x);
            } else if (v->type == T_STRING) { fmi2String x = value; s = SetString(c, &v->vr, 1, &x); }
            if (s > fmi2Warning) { fprintf(stderr, "setting %s = %s failed\n", name, value); return 1; }
        }
        fclose(params);
        for (i = 0; i < n_in; ++i) {
            if (in[i]->type != T_REAL) { fprintf(stderr, "input %s is not Real\n", in[i]->name); return 2; }
        }
        if (ExitInitializationMode(c) > fmi2Warning) return 1;
        if (argc > 7) {
            out = fopen(argv[7], "w");
            if (!out) { perror(argv[7]); return 2; }
            fprintf(out, "time");
            for (i = 0; i < d.n; ++i)
                if (d.v[i].output && d.v[i].type == T_REAL) fprintf(out, ",%s", d.v[i].name);
            fprintf(out, "\n");
        }
        /* row k: the inputs of the step from the communication point t_first + k h (the row's
         * own time must agree: the CSV is sampled at the instance's interval) */
        do {
            const double t = t_first + (double)steps * h;
            const double t_row = atof(strtok(row, ","));
            for (i = 0; i < n_in; ++i) {
                const char *field = strtok(NULL, ",");
                if (!field) { fprintf(stderr, "row %ld has %d of %d inputs\n", steps + 1, i, n_in); return 2; }
                in_val[i] = atof(field);
            }
            if (t_row < t - 0.01 * h || t_row > t + 0.01 * h) {
                fprintf(stderr, "row %ld at t = %g s, expected %g s: resample the CSV at the step %g s\n",
                        steps + 1, t_row, t, h);
                return 2;
            }
            if (SetReal(c, in_vr, (size_t)n_in, in_val) > fmi2Warning) { fprintf(stderr, "SetReal failed at %g\n", t); return 1; }
            if (DoStep(c, t, h, fmi2True) > fmi2Warning) { fprintf(stderr, "doStep failed at %g\n", t); return 1; }
            if ((n_out[0] && GetReal(c, out_vr[0], (size_t)n_out[0], out_real) > fmi2Warning) ||
                (n_out[1] && GetInteger(c, out_vr[1], (size_t)n_out[1], out_int) > fmi2Warning) ||
                (n_out[2] && GetBoolean(c, out_vr[2], (size_t)n_out[2], out_bool) > fmi2Warning)) {
                fprintf(stderr, "getting outputs failed at %g\n", t);
                return 1;
            }
            steps++;
            t_last = t + h;
            if (out) {
                fprintf(out, "%.17g", t_last);
                for (i = 0; i < n_out[0]; ++i) fprintf(out, ",%.17g", out_real[i]);
                fprintf(out, "\n");
            }
            if (max_steps > 0 && steps >= max_steps) break;
        } while (fgets(row, sizeof row, csv));
        fclose(csv);
        if (out) fclose(out);
        printf("%s: %ld steps of %g s from %g to %g s; %d inputs, outputs %d Real, %d Integer, %d Boolean\n",
               d.id, steps, h, t_first, t_last, n_in, n_out[0], n_out[1], n_out[2]);
        Terminate(c);
        FreeInstance(c);
    }
    return 0;
}
