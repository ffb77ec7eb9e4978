/* The one FMI 2.0 Co-Simulation glue shared by every FMU (see fmu_glue.h).
 *
 * Every fmi2 function has the same shape:
 *     BEGIN_CALL(allowed states)   the instance exists and the call is allowed now
 *     ARG_NOT_NULL(p)              each pointer argument, refused with a log line
 *     CALL(expr) / FAIL(...)       the work; an error leaves for the exit
 *     END_CALL                     the one exit: Error -> error state, Fatal -> fatal state,
 *                                  and an error that nothing logged gets a line naming the call
 * FMU states carry a header (format version, instantiation token, payload size, checksum)
 * and every restored state is checked before it replaces the instance's data. */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmu_glue.h"

enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT_MODE    = 1 << 1,
    ST_STEP_DONE    = 1 << 2,
    ST_TERMINATED   = 1 << 3,
    ST_ERROR        = 1 << 4,
    ST_FATAL        = 1 << 5
};
#define ST_ANY (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_DONE | ST_TERMINATED | ST_ERROR | ST_FATAL)
#define ST_GET (ST_INIT_MODE | ST_STEP_DONE | ST_TERMINATED | ST_ERROR)
#define ST_SET (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_DONE)
#define ST_STATE (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_DONE | ST_TERMINATED | ST_ERROR)

static const char *const category_names[LOG_N_CATEGORIES] = {
    "logEvents", "logStatusWarning", "logStatusError", "logAll"
};

static const char *state_name(int st) {
    switch (st) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INIT_MODE: return "initialization mode";
    case ST_STEP_DONE: return "step complete";
    case ST_TERMINATED: return "terminated";
    case ST_ERROR: return "error";
    default: return "fatal";
    }
}

/* ---------------- logging ---------------- */

/* Format and send one message.  The formatted text is passed as the message itself
 * with '%' doubled: an importer that formats the message and one that prints it as
 * it is both show it right. */
static void send_log(const fmi2CallbackFunctions *cb, const char *instance, fmi2Status status, const char *category,
                     const char *fmt, va_list ap) {
    char buf[2048], msg[4096];
    size_t i, k = 0;
    vsnprintf(buf, sizeof buf, fmt, ap);
    for (i = 0; buf[i] && k + 2 < sizeof msg; ++i) {
        if (buf[i] == '%') msg[k++] = '%';
        msg[k++] = buf[i];
    }
    msg[k] = '\0';
    cb->logger(cb->componentEnvironment, instance, status, category, msg);
}

static void cb_log(const fmi2CallbackFunctions *cb, const char *instance, fmi2Status status, const char *fmt, ...)
#ifdef __GNUC__
    __attribute__((format(printf, 4, 5)))
#endif
    ;
static void cb_log(const fmi2CallbackFunctions *cb, const char *instance, fmi2Status status, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    send_log(cb, instance, status, "logStatusError", fmt, ap);
    va_end(ap);
}

void glue_log(ModelInstance *m, fmi2Status status, LogCategory cat, const char *fmt, ...) {
    va_list ap;
    if (!m || !m->cb.logger) return;
    if (status < fmi2Warning && !(m->logging_on && (m->category_on[cat] || m->category_on[LOG_ALL])))
        return;
    if (status >= fmi2Error) m->error_lines++;
    va_start(ap, fmt);
    send_log(&m->cb, m->instance_name, status, category_names[cat], fmt, ap);
    va_end(ap);
}

/* ---------------- the pattern of every fmi2 function ---------------- */

/* The call is allowed in the instance's current state; else a log line. */
static int call_allowed(ModelInstance *m, const char *fn, int mask) {
    if (m->fmi_state & mask) return 1;
    glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s must not be called in state '%s'", fn, state_name(m->fmi_state));
    return 0;
}

/* The one exit: escalate the FMI state, and never return an error without a log line. */
static fmi2Status end_call(ModelInstance *m, const char *fn, fmi2Status status, unsigned long error_lines_before) {
    if (status >= fmi2Error && m->error_lines == error_lines_before)
        glue_log(m, status, LOG_STATUS_ERROR, "%s failed", fn);
    if (status == fmi2Fatal) m->fmi_state = ST_FATAL;
    else if (status == fmi2Error && m->fmi_state != ST_FATAL) m->fmi_state = ST_ERROR;
    return status;
}

/* A NULL instance cannot log (its logger is inside it): plain fmi2Error. */
#define BEGIN_CALL(mask)                                                   \
    ModelInstance *const m = (ModelInstance *)c;                           \
    const char *const fn = __func__;                                       \
    fmi2Status status = fmi2OK;                                            \
    unsigned long error_lines_before;                                      \
    if (!m) return fmi2Error;                                              \
    error_lines_before = m->error_lines;                                   \
    if (!call_allowed(m, fn, (mask))) { status = fmi2Error; goto END; }

#define ARG_NOT_NULL(p)                                                    \
    do {                                                                   \
        if (!(p)) FAIL("%s: argument %s is NULL", fn, #p);                 \
    } while (0)

/* Run one part of the call; keep the worst status, leave on an error. */
#define CALL(expr)                                                         \
    do {                                                                   \
        const fmi2Status call_status_ = (expr);                            \
        if (call_status_ > status) status = call_status_;                  \
        if (status > fmi2Warning) goto END;                                \
    } while (0)

#define FAIL(...)                                                          \
    do {                                                                   \
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, __VA_ARGS__);             \
        status = fmi2Error;                                                \
        goto END;                                                          \
    } while (0)

/* Leave with an error that a helper has logged already. */
#define LEAVE_WITH_ERROR()                                                 \
    do {                                                                   \
        status = fmi2Error;                                                \
        goto END;                                                          \
    } while (0)

#define END_CALL \
    END:         \
    return end_call(m, fn, status, error_lines_before)

/* ---------------- services for the models ---------------- */

fmi2Status glue_check_index(ModelInstance *m, long long value, long long lo, long long hi, const char *name_fmt, ...) {
    char name[128];
    va_list ap;
    if (value >= lo && value <= hi) return fmi2OK;
    va_start(ap, name_fmt);
    vsnprintf(name, sizeof name, name_fmt, ap);
    va_end(ap);
    glue_log(m, fmi2Error, LOG_STATUS_ERROR, "FMU state: %s = %lld is outside [%lld, %lld]", name, value, lo, hi);
    return fmi2Error;
}

fmi2Status glue_check_finite(ModelInstance *m, const double *x, size_t n, const char *name_fmt, ...) {
    char name[128];
    va_list ap;
    size_t i;
    for (i = 0; i < n && isfinite(x[i]); ++i) continue;
    if (i == n) return fmi2OK;
    va_start(ap, name_fmt);
    vsnprintf(name, sizeof name, name_fmt, ap);
    va_end(ap);
    if (n == 1)
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "FMU state: %s = %g is not a finite number", name, x[i]);
    else
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "FMU state: %s[%lu] = %g is not a finite number", name,
                 (unsigned long)i, x[i]);
    return fmi2Error;
}

fmi2Status glue_run_samples(ModelInstance *m, double h, double ts, long long *next,
                            void (*take)(ModelInstance *m, long long k, double tk)) {
    const double t0 = m->snap.start_time;
    const double t_end = m->snap.time + h - 1e-6 * ts;
    const double due = (t_end - t0) / ts - (double)*next;  /* bounded before the loop runs */
    if (due > (double)GLUE_MAX_SUBSTEPS) {
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "a step of %g s holds %.3g controller samples (sample_time = %g s), "
                 "more than %ld: use shorter communication steps", h, due, ts, GLUE_MAX_SUBSTEPS);
        return fmi2Error;
    }
    for (;;) {
        const double tk = t0 + (double)*next * ts;
        if (!(tk < t_end)) break;
        take(m, *next, tk);
        *next += 1;
    }
    return fmi2OK;
}

long long glue_samples(double duration, double ts) {
    return (long long)floor(duration / ts + 0.5);
}

static void decode_uri_path(const char *uri, char *out, size_t n) {
    const char *p = uri;
    size_t k = 0;
    out[0] = '\0';
    if (!uri) return;
    if (strncmp(p, "file://", 7) == 0) {
        p += 7;
        /* file://host/path: skip an authority up to the next '/' */
        if (*p != '/') { while (*p && *p != '/') ++p; }
    } else if (strncmp(p, "file:", 5) == 0) {
        p += 5;
    } else {
        return; /* only local files are supported */
    }
    while (*p && k + 1 < n) {
        if (p[0] == '%' && p[1] && p[2]) {
            char hex[3] = { p[1], p[2], 0 };
            out[k++] = (char)strtol(hex, NULL, 16);
            p += 3;
        } else {
            out[k++] = *p++;
        }
    }
    out[k] = '\0';
    if (k > 0 && out[k - 1] != '/' && k + 1 < n) { out[k++] = '/'; out[k] = '\0'; }
}

void glue_resolve_path(const ModelInstance *m, const char *name, char *out, size_t out_size) {
    FILE *f;
    if (!name) name = "";
    if (name[0] == '/' || m->resource_dir[0] == '\0') {
        snprintf(out, out_size, "%s", name);
        return;
    }
    snprintf(out, out_size, "%s%s", m->resource_dir, name);
    f = fopen(out, "rb");
    if (f) { fclose(f); return; }
    snprintf(out, out_size, "%s", name); /* relative to the working directory */
}

static void reset_snapshot(ModelInstance *m) {
    memset(&m->snap, 0, sizeof m->snap);
    model_set_start_values(&m->snap.v);
}

static int time_ok(double t) { return isfinite(t) && fabs(t) <= GLUE_MAX_TIME; }

/* Communication points are equal within rounding of the importer's time sums. */
static double time_tolerance(double t) { return 1e-9 * (1.0 + fabs(t)); }

/* ---------------- inquire version, logging ---------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[]) {
    size_t i;
    int k;
    BEGIN_CALL(ST_ANY);
    if (nCategories > 0) ARG_NOT_NULL(categories);
    m->logging_on = loggingOn ? 1 : 0;
    for (k = 0; k < LOG_N_CATEGORIES; ++k) m->category_on[k] = nCategories == 0 ? m->logging_on : 0;
    for (i = 0; i < nCategories; ++i) {
        int found = 0;
        if (!categories[i]) FAIL("%s: categories[%lu] is NULL", fn, (unsigned long)i);
        for (k = 0; k < LOG_N_CATEGORIES; ++k) {
            if (strcmp(categories[i], category_names[k]) == 0) {
                m->category_on[k] = m->logging_on;
                found = 1;
            }
        }
        if (!found) FAIL("%s: unknown log category '%.64s'", fn, categories[i]);
    }
    END_CALL;
}

/* ---------------- life cycle ---------------- */

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    ModelInstance *m;
    int k;
    (void)visible;
    if (!functions || !functions->logger) return NULL; /* nobody to tell */
    if (!instanceName || !instanceName[0]) {
        cb_log(functions, "?", fmi2Error, "fmi2Instantiate: missing instance name (argument instanceName)");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        cb_log(functions, instanceName, fmi2Error, "fmi2Instantiate: %s supports Co-Simulation only", MODEL_IDENTIFIER_STR);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        cb_log(functions, instanceName, fmi2Error, "fmi2Instantiate: GUID '%.64s' does not match '%s'",
               fmuGUID ? fmuGUID : "(null)", INSTANTIATION_TOKEN);
        return NULL;
    }
    m = (ModelInstance *)calloc(1, sizeof *m);
    if (!m) {
        cb_log(functions, instanceName, fmi2Fatal, "fmi2Instantiate: out of memory");
        return NULL;
    }
    m->cb = *functions;
    snprintf(m->instance_name, sizeof m->instance_name, "%s", instanceName);
    decode_uri_path(fmuResourceLocation, m->resource_dir, sizeof m->resource_dir);
    m->logging_on = loggingOn ? 1 : 0;
    for (k = 0; k < LOG_N_CATEGORIES; ++k) m->category_on[k] = m->logging_on;
    m->fmi_state = ST_INSTANTIATED;
    reset_snapshot(m);
    return m;
}

void fmi2FreeInstance(fmi2Component c) {
    ModelInstance *m = (ModelInstance *)c;
    if (!m) return;
    model_free(m);
    free(m);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    BEGIN_CALL(ST_INSTANTIATED);
    (void)toleranceDefined; (void)tolerance;
    if (!time_ok(startTime))
        FAIL("%s: start time %g must be a finite number within +-%g s", fn, startTime, GLUE_MAX_TIME);
    if (stopTimeDefined && !(time_ok(stopTime) && stopTime >= startTime))
        FAIL("%s: stop time %g must be a finite number >= the start time %g and within +-%g s", fn, stopTime,
             startTime, GLUE_MAX_TIME);
    m->snap.start_time = startTime;
    m->snap.time = startTime;
    m->snap.stop_time = stopTimeDefined ? stopTime : 0.0;
    m->snap.stop_time_defined = stopTimeDefined ? 1 : 0;
    END_CALL;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    BEGIN_CALL(ST_INSTANTIATED);
    m->fmi_state = ST_INIT_MODE;
    END_CALL;
}

static int value_in_range(const VarInfo *vi, double x) {
    if (vi->has_min && x < vi->min) return 0;
    if (vi->has_max && x > vi->max) return 0;
    return 1;
}

static void *value_address(ModelInstance *m, const VarInfo *vi) {
    return (char *)&m->snap.v + vi->offset;
}

static double numeric_value(ModelInstance *m, const VarInfo *vi) {
    if (vi->type == VT_REAL) return *(const double *)value_address(m, vi);
    return (double)*(const int *)value_address(m, vi);
}

static void range_text(const VarInfo *vi, char *buf, size_t n) {
    if (vi->has_min && vi->has_max) snprintf(buf, n, "[%g, %g]", vi->min, vi->max);
    else if (vi->has_min) snprintf(buf, n, ">= %g", vi->min);
    else snprintf(buf, n, "<= %g", vi->max);
}

/* Check every parameter and input against its min/max; NaN and +-Inf are never valid. */
static fmi2Status check_ranges(ModelInstance *m) {
    size_t i;
    fmi2Status s = fmi2OK;
    for (i = 0; i < model_n_vars; ++i) {
        const VarInfo *vi = &model_var_info[i];
        double x;
        char r[96];
        if (vi->type == VT_STRING || vi->type == VT_BOOLEAN) continue;
        if (vi->causality != CA_PARAMETER && vi->causality != CA_INPUT) continue;
        x = numeric_value(m, vi);
        if (!isfinite(x)) {
            glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s %s = %g is not a finite number",
                     vi->causality == CA_INPUT ? "input" : "parameter", vi->name, x);
            s = fmi2Error;
        } else if (!value_in_range(vi, x)) {
            range_text(vi, r, sizeof r);
            glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s %s = %g %s is outside the valid range %s",
                     vi->causality == CA_INPUT ? "input" : "parameter", vi->name, x, vi->unit, r);
            s = fmi2Error;
        }
    }
    return s;
}

/* Range checks, model validation and the initial state from the current parameters and
 * inputs; run at exit initialization, and before outputs are read in initialization mode. */
static fmi2Status initialize_model(ModelInstance *m) {
    fmi2Status s = check_ranges(m);
    m->snap.model_initialized = 0;
    if (s == fmi2OK) s = model_validate(m);
    if (s <= fmi2Warning) {
        const fmi2Status si = model_initialize(m);
        if (si > s) s = si;  /* keep a warning from validation */
    }
    if (s <= fmi2Warning) m->snap.model_initialized = 1;
    return s;
}

/* The outputs from the state and the inputs; a status OK promises finite Real outputs. */
static fmi2Status compute_outputs(ModelInstance *m, const char *fn) {
    /* the Real outputs are the first doubles of ModelData in table order (model_vars.h): the i-th is the
     * variable model_real_outputs[i] */
    const double *y = (const double *)&m->snap.v;
    size_t i;
    m->snap.outputs_valid = 0;
    model_outputs(m);
    for (i = 0; i < model_n_real_outputs; ++i) {
        if (!isfinite(y[i])) {
            const VarInfo *vi = &model_var_info[model_real_outputs[i]];
            glue_log(m, fmi2Error, LOG_STATUS_ERROR,
                     "%s: output %s = %g at t = %.9g s is not a finite number (state or inputs beyond what the "
                     "model can represent)", fn, vi->name, y[i], m->snap.time);
            return fmi2Error;
        }
    }
    m->snap.outputs_valid = 1;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    BEGIN_CALL(ST_INIT_MODE);
    CALL(initialize_model(m));
    CALL(compute_outputs(m, fn));
    m->fmi_state = ST_STEP_DONE;
    END_CALL;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    BEGIN_CALL(ST_STEP_DONE | ST_ERROR);
    m->fmi_state = ST_TERMINATED;
    END_CALL;
}

fmi2Status fmi2Reset(fmi2Component c) {
    BEGIN_CALL(ST_ANY & ~ST_FATAL);
    model_free(m);
    m->ext = NULL;
    reset_snapshot(m);
    m->fmi_state = ST_INSTANTIATED;
    END_CALL;
}

/* ---------------- get / set ---------------- */

/* The log line of a value reference that lookup refuses. */
static const VarInfo *lookup_refused(ModelInstance *m, const char *fn, fmi2ValueReference vr) {
    static const char *const type_names[] = { "Real", "Integer", "Boolean", "String" };
    if (vr >= model_n_vars)
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: unknown value reference %u", fn, vr);
    else
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: variable %s (value reference %u) is of type %s",
                 fn, model_var_info[vr].name, vr, type_names[model_var_info[vr].type]);
    return NULL;
}

/* The descriptor of value reference vr if it is of the given type (inlined: it runs for every value
 * of every get and set). */
static inline const VarInfo *lookup(ModelInstance *m, const char *fn, fmi2ValueReference vr, VarType type) {
    if (vr < model_n_vars && model_var_info[vr].type == type) return &model_var_info[vr];
    return lookup_refused(m, fn, vr);
}

/* Outputs for the current inputs.  In initialization mode the state is first initialised from
 * the parameters and inputs set so far, so an importer reading outputs there gets real values. */
static fmi2Status ensure_outputs(ModelInstance *m, const char *fn) {
    if (m->snap.outputs_valid) return fmi2OK;
    if (m->fmi_state & ST_INIT_MODE) {
        const fmi2Status s = initialize_model(m);
        if (s > fmi2Warning) return s;
    } else if (!(m->fmi_state & ST_STEP_DONE)) {
        return fmi2OK;  /* terminated or error: the last values, for diagnosis */
    }
    return compute_outputs(m, fn);
}

/* May this variable be set now?  Inputs and parameters before/at init,
 * inputs and tunable parameters during stepping; never outputs or locals. */
static inline int settable(ModelInstance *m, const char *fn, const VarInfo *vi) {
    if (vi->causality == CA_INPUT) return 1;
    if (vi->causality == CA_PARAMETER &&
        ((m->fmi_state & (ST_INSTANTIATED | ST_INIT_MODE)) || vi->variability == VA_TUNABLE))
        return 1;
    glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: variable %s cannot be set in state '%s'", fn, vi->name,
             state_name(m->fmi_state));
    return 0;
}

/* The log line of a value that set_value_ok refuses; 0. */
static int set_value_refused(ModelInstance *m, const char *fn, const VarInfo *vi, double x) {
    char r[96];
    if (isnan(x) || isinf(x)) {
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: %s = %g is not a finite number", fn, vi->name, x);
        return 0;
    }
    range_text(vi, r, sizeof r);
    glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: %s = %g %s is outside the valid range %s", fn, vi->name, x,
             vi->unit, r);
    return 0;
}

/* A value set during stepping is checked at once; before that, at exit initialization
 * (inlined: it runs for every value set). */
static inline int set_value_ok(ModelInstance *m, const char *fn, const VarInfo *vi, double x) {
    if (!(m->fmi_state & ST_STEP_DONE) && vi->causality == CA_PARAMETER) return 1;
    if (x >= vi->lo && x <= vi->hi) return 1;  /* false for NaN and +-inf too */
    return set_value_refused(m, fn, vi, x);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    size_t i;
    BEGIN_CALL(ST_GET);
    if (nvr > 0) { ARG_NOT_NULL(vr); ARG_NOT_NULL(value); }
    CALL(ensure_outputs(m, fn));
    for (i = 0; i < nvr; ++i) {
        const VarInfo *vi = lookup(m, fn, vr[i], VT_REAL);
        if (!vi) LEAVE_WITH_ERROR();
        value[i] = *(const double *)value_address(m, vi);
    }
    END_CALL;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    size_t i;
    BEGIN_CALL(ST_GET);
    if (nvr > 0) { ARG_NOT_NULL(vr); ARG_NOT_NULL(value); }
    CALL(ensure_outputs(m, fn));
    for (i = 0; i < nvr; ++i) {
        const VarInfo *vi = lookup(m, fn, vr[i], VT_INTEGER);
        if (!vi) LEAVE_WITH_ERROR();
        value[i] = *(const int *)value_address(m, vi);
    }
    END_CALL;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    size_t i;
    BEGIN_CALL(ST_GET);
    if (nvr > 0) { ARG_NOT_NULL(vr); ARG_NOT_NULL(value); }
    CALL(ensure_outputs(m, fn));
    for (i = 0; i < nvr; ++i) {
        const VarInfo *vi = lookup(m, fn, vr[i], VT_BOOLEAN);
        if (!vi) LEAVE_WITH_ERROR();
        value[i] = *(const int *)value_address(m, vi) ? fmi2True : fmi2False;
    }
    END_CALL;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    size_t i;
    BEGIN_CALL(ST_GET);
    if (nvr > 0) { ARG_NOT_NULL(vr); ARG_NOT_NULL(value); }
    for (i = 0; i < nvr; ++i) {
        const VarInfo *vi = lookup(m, fn, vr[i], VT_STRING);
        if (!vi) LEAVE_WITH_ERROR();
        value[i] = (const char *)value_address(m, vi);
    }
    END_CALL;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    BEGIN_CALL(ST_SET);
    if (nvr > 0) { ARG_NOT_NULL(vr); ARG_NOT_NULL(value); }
    for (i = 0; i < nvr; ++i) {
        const VarInfo *vi = lookup(m, fn, vr[i], VT_REAL);
        if (!vi || !settable(m, fn, vi) || !set_value_ok(m, fn, vi, value[i]))
            LEAVE_WITH_ERROR();
        *(double *)value_address(m, vi) = value[i];
        m->snap.outputs_valid = 0;
    }
    END_CALL;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    size_t i;
    BEGIN_CALL(ST_SET);
    if (nvr > 0) { ARG_NOT_NULL(vr); ARG_NOT_NULL(value); }
    for (i = 0; i < nvr; ++i) {
        const VarInfo *vi = lookup(m, fn, vr[i], VT_INTEGER);
        if (!vi || !settable(m, fn, vi) || !set_value_ok(m, fn, vi, (double)value[i]))
            LEAVE_WITH_ERROR();
        *(int *)value_address(m, vi) = value[i];
        m->snap.outputs_valid = 0;
    }
    END_CALL;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    size_t i;
    BEGIN_CALL(ST_SET);
    if (nvr > 0) { ARG_NOT_NULL(vr); ARG_NOT_NULL(value); }
    for (i = 0; i < nvr; ++i) {
        const VarInfo *vi = lookup(m, fn, vr[i], VT_BOOLEAN);
        if (!vi || !settable(m, fn, vi)) LEAVE_WITH_ERROR();
        *(int *)value_address(m, vi) = value[i] ? 1 : 0;
        m->snap.outputs_valid = 0;
    }
    END_CALL;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    size_t i;
    BEGIN_CALL(ST_SET);
    if (nvr > 0) { ARG_NOT_NULL(vr); ARG_NOT_NULL(value); }
    for (i = 0; i < nvr; ++i) {
        const VarInfo *vi = lookup(m, fn, vr[i], VT_STRING);
        if (!vi || !settable(m, fn, vi)) LEAVE_WITH_ERROR();
        if (!value[i]) FAIL("%s: value[%lu] (%s) is NULL", fn, (unsigned long)i, vi->name);
        if (strlen(value[i]) >= GLUE_STRING_MAX)
            FAIL("%s: %s is longer than %d characters", fn, vi->name, GLUE_STRING_MAX - 1);
        snprintf((char *)value_address(m, vi), GLUE_STRING_MAX, "%s", value[i]);
        m->snap.outputs_valid = 0;
    }
    END_CALL;
}

/* ---------------- FMU state ----------------
 * An fmi2FMUstate points to a StoredState; serialized, it is the header followed by the
 * Snapshot, byte for byte (the layout of this build: not portable between platforms). */

#define STATE_MAGIC "abscoFMU"       /* 8 bytes, no NUL */
#define STATE_FORMAT_VERSION 2u      /* 1: the bare Snapshot behind a 32-bit magic number */
#define STATE_TOKEN_SIZE 64

typedef struct {
    char magic[8];
    char token[STATE_TOKEN_SIZE];    /* INSTANTIATION_TOKEN of the model, NUL-padded */
    uint64_t payload_size;           /* sizeof(Snapshot) of the model that wrote it */
    uint32_t format_version;
    uint32_t checksum;               /* FNV-1a (32 bit) over the payload; 0 in memory */
} StateHeader;

typedef struct {
    StateHeader header;
    Snapshot snap;
} StoredState;

/* compile-time checks: no padding inside the header, room for the token */
typedef char state_header_is_packed[(sizeof(StateHeader) == 8 + STATE_TOKEN_SIZE + 8 + 4 + 4) ? 1 : -1];
typedef char state_token_fits[(sizeof(INSTANTIATION_TOKEN) <= STATE_TOKEN_SIZE) ? 1 : -1];

static uint32_t fnv1a(const unsigned char *p, size_t n) {
    uint32_t h = 2166136261u;
    size_t i;
    for (i = 0; i < n; ++i) { h ^= p[i]; h *= 16777619u; }
    return h;
}

static void make_header(StateHeader *h) {
    memset(h, 0, sizeof *h);
    memcpy(h->magic, STATE_MAGIC, sizeof h->magic);
    memcpy(h->token, INSTANTIATION_TOKEN, sizeof(INSTANTIATION_TOKEN));
    h->payload_size = sizeof(Snapshot);
    h->format_version = STATE_FORMAT_VERSION;
}

/* The header identifies a state of this model in this layout; logs which field does not. */
static int header_ok(ModelInstance *m, const char *fn, const StateHeader *h) {
    if (memcmp(h->magic, STATE_MAGIC, sizeof h->magic) != 0) {
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: not an FMU state of this glue (magic bytes differ)", fn);
        return 0;
    }
    if (h->format_version != STATE_FORMAT_VERSION) {
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: state format version %u, this FMU reads version %u", fn,
                 (unsigned)h->format_version, STATE_FORMAT_VERSION);
        return 0;
    }
    if (memcmp(h->token, INSTANTIATION_TOKEN, sizeof(INSTANTIATION_TOKEN)) != 0) {
        char shown[STATE_TOKEN_SIZE + 1];
        size_t i;
        for (i = 0; i < STATE_TOKEN_SIZE && h->token[i]; ++i)  /* the token as text, if it is text */
            shown[i] = (h->token[i] >= 0x20 && h->token[i] < 0x7f) ? h->token[i] : '?';
        shown[i] = '\0';
        glue_log(m, fmi2Error, LOG_STATUS_ERROR,
                 "%s: the state belongs to the model with instantiation token '%s', this is %s %s", fn, shown,
                 MODEL_IDENTIFIER_STR, INSTANTIATION_TOKEN);
        return 0;
    }
    if (h->payload_size != sizeof(Snapshot)) {
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: state payload of %llu bytes, this model's state has %lu", fn,
                 (unsigned long long)h->payload_size, (unsigned long)sizeof(Snapshot));
        return 0;
    }
    return 1;
}

static int flag_ok(ModelInstance *m, const char *fn, const char *name, int x) {
    if (x == 0 || x == 1) return 1;
    glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: FMU state: flag %s = %d must be 0 or 1", fn, name, x);
    return 0;
}

/* The glue's fields and the variables of a restored snapshot (held by the scratch instance p). */
static fmi2Status check_snapshot_glue(ModelInstance *p, const char *fn) {
    const Snapshot *s = &p->snap;
    size_t i;
    if (!flag_ok(p, fn, "stop_time_defined", s->stop_time_defined) || !flag_ok(p, fn, "outputs_valid", s->outputs_valid)
        || !flag_ok(p, fn, "model_initialized", s->model_initialized))
        return fmi2Error;
    if (!time_ok(s->start_time) || !time_ok(s->time) || s->time < s->start_time - time_tolerance(s->start_time)) {
        glue_log(p, fmi2Error, LOG_STATUS_ERROR, "%s: FMU state: time %g / start time %g must be finite, within "
                 "+-%g s, time >= start time", fn, s->time, s->start_time, GLUE_MAX_TIME);
        return fmi2Error;
    }
    if (s->stop_time_defined && !(time_ok(s->stop_time) && s->stop_time >= s->start_time &&
                                  s->time <= s->stop_time + time_tolerance(s->stop_time))) {
        glue_log(p, fmi2Error, LOG_STATUS_ERROR, "%s: FMU state: stop time %g must be finite, >= start time %g and "
                 ">= time %g", fn, s->stop_time, s->start_time, s->time);
        return fmi2Error;
    }
    for (i = 0; i < model_n_vars; ++i) {  /* strings first: later messages may print them */
        const VarInfo *vi = &model_var_info[i];
        if (vi->type == VT_STRING && !memchr(value_address(p, vi), '\0', GLUE_STRING_MAX)) {
            glue_log(p, fmi2Error, LOG_STATUS_ERROR, "%s: FMU state: string %s is not terminated within %d bytes",
                     fn, vi->name, GLUE_STRING_MAX);
            return fmi2Error;
        }
    }
    for (i = 0; i < model_n_vars; ++i) {
        const VarInfo *vi = &model_var_info[i];
        if (vi->type == VT_BOOLEAN && (vi->causality == CA_PARAMETER || vi->causality == CA_INPUT) &&
            !flag_ok(p, fn, vi->name, *(const int *)value_address(p, vi)))
            return fmi2Error;
        if (vi->type == VT_REAL && vi->causality == CA_OUTPUT && s->outputs_valid &&
            !isfinite(*(const double *)value_address(p, vi))) {
            glue_log(p, fmi2Error, LOG_STATUS_ERROR, "%s: FMU state: output %s = %g is not a finite number", fn,
                     vi->name, *(const double *)value_address(p, vi));
            return fmi2Error;
        }
    }
    if (check_ranges(p) != fmi2OK) return fmi2Error;
    if (model_validate(p) > fmi2Warning) return fmi2Error;
    return fmi2OK;
}

/* Check a candidate snapshot on a scratch copy of the instance, so that nothing of m changes
 * before the candidate is known to be safe. */
static fmi2Status check_snapshot(ModelInstance *m, const char *fn, const Snapshot *cand) {
    ModelInstance *p = (ModelInstance *)malloc(sizeof *p);
    fmi2Status s;
    if (!p) {
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: out of memory", fn);
        return fmi2Error;
    }
    memcpy(p, m, sizeof *p);
    p->snap = *cand;
    s = check_snapshot_glue(p, fn);
    if (s == fmi2OK && cand->model_initialized) s = model_check_state(p) > fmi2Warning ? fmi2Error : fmi2OK;
    m->error_lines = p->error_lines;  /* the scratch copy logged for m */
    free(p);
    if (s != fmi2OK)
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: the FMU state is not valid for %s (see above); the instance's "
                 "variables and model state are unchanged", fn, MODEL_IDENTIFIER_STR);
    return s;
}

/* *state is NULL (allocate) or one of this model's states (reuse). */
static fmi2Status state_target(ModelInstance *m, const char *fn, fmi2FMUstate *state, StoredState **out) {
    if (*state) {
        if (!header_ok(m, fn, &((StoredState *)*state)->header)) return fmi2Error;
        *out = (StoredState *)*state;
        return fmi2OK;
    }
    *out = (StoredState *)malloc(sizeof **out);
    if (!*out) {
        glue_log(m, fmi2Error, LOG_STATUS_ERROR, "%s: out of memory", fn);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    StoredState *st;
    BEGIN_CALL(ST_STATE);
    ARG_NOT_NULL(state);
    CALL(state_target(m, fn, state, &st));
    make_header(&st->header);
    st->snap = m->snap;
    *state = st;
    END_CALL;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    const StoredState *st = (const StoredState *)state;
    BEGIN_CALL(ST_STATE);
    ARG_NOT_NULL(state);
    if (!header_ok(m, fn, &st->header)) LEAVE_WITH_ERROR();
    if (!st->snap.model_initialized && !(m->fmi_state & (ST_INSTANTIATED | ST_INIT_MODE)))
        FAIL("%s: the state was taken before initialization; it can be restored only before "
             "fmi2ExitInitializationMode (the instance is in state '%s')", fn, state_name(m->fmi_state));
    CALL(check_snapshot(m, fn, &st->snap));
    m->snap = st->snap;
    if (m->fmi_state & (ST_TERMINATED | ST_ERROR)) m->fmi_state = ST_STEP_DONE;
    END_CALL;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    BEGIN_CALL(ST_STATE);
    ARG_NOT_NULL(state);
    free(*state);
    *state = NULL;
    END_CALL;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    BEGIN_CALL(ST_STATE);
    ARG_NOT_NULL(state);
    ARG_NOT_NULL(size);
    *size = sizeof(StateHeader) + sizeof(Snapshot);
    END_CALL;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    const StoredState *st = (const StoredState *)state;
    StateHeader h;
    BEGIN_CALL(ST_STATE);
    ARG_NOT_NULL(state);
    ARG_NOT_NULL(bytes);
    if (size < sizeof(StateHeader) + sizeof(Snapshot))
        FAIL("%s: buffer of %lu bytes, need %lu", fn, (unsigned long)size,
             (unsigned long)(sizeof(StateHeader) + sizeof(Snapshot)));
    if (!header_ok(m, fn, &st->header)) LEAVE_WITH_ERROR();
    h = st->header;
    h.checksum = fnv1a((const unsigned char *)&st->snap, sizeof st->snap);
    memcpy(bytes, &h, sizeof h);
    memcpy(bytes + sizeof h, &st->snap, sizeof st->snap);
    END_CALL;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    StateHeader h;
    StoredState *st;
    uint32_t sum;
    BEGIN_CALL(ST_STATE);
    ARG_NOT_NULL(bytes);
    ARG_NOT_NULL(state);
    if (size < sizeof h)
        FAIL("%s: %lu bytes given, fewer than the %lu of the state header", fn, (unsigned long)size,
             (unsigned long)sizeof h);
    memcpy(&h, bytes, sizeof h);  /* bytes may be unaligned */
    if (!header_ok(m, fn, &h)) LEAVE_WITH_ERROR();
    if (size != sizeof h + h.payload_size)
        FAIL("%s: %lu bytes given, the header says %lu", fn, (unsigned long)size,
             (unsigned long)(sizeof h + h.payload_size));
    sum = fnv1a((const unsigned char *)bytes + sizeof h, sizeof(Snapshot));
    if (sum != h.checksum)
        FAIL("%s: checksum %08lx of the data does not match %08lx of the header (truncated or changed)", fn,
             (unsigned long)sum, (unsigned long)h.checksum);
    CALL(state_target(m, fn, state, &st));
    h.checksum = 0;
    st->header = h;
    memcpy(&st->snap, bytes + sizeof h, sizeof st->snap);
    *state = st;
    END_CALL;
}

/* ---------------- not supported by these FMUs ---------------- */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    BEGIN_CALL(ST_ANY);
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    FAIL("%s is not supported (providesDirectionalDerivative=false)", fn);
    END_CALL;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    BEGIN_CALL(ST_ANY);
    (void)vr; (void)nvr; (void)order; (void)value;
    FAIL("%s is not supported (canInterpolateInputs=false)", fn);
    END_CALL;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    BEGIN_CALL(ST_ANY);
    (void)vr; (void)nvr; (void)order; (void)value;
    FAIL("%s is not supported (maxOutputDerivativeOrder=0)", fn);
    END_CALL;
}

/* ---------------- stepping ---------------- */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    const double t0 = currentCommunicationPoint, H = communicationStepSize;
    double t_end, hmax, n_steps, h;
    long n, k;
    BEGIN_CALL(ST_STEP_DONE);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!isfinite(t0)) FAIL("%s: communication point %g is not a finite number", fn, t0);
    if (!isfinite(H) || H < 0.0) FAIL("%s: communication step size %g must be a finite number >= 0", fn, H);
    if (fabs(t0 - m->snap.time) > time_tolerance(t0))
        FAIL("%s: communication point %.12g differs from the FMU time %.12g", fn, t0, m->snap.time);
    t_end = t0 + H;
    if (!time_ok(t_end)) FAIL("%s: a step to %g s goes beyond +-%g s", fn, t_end, GLUE_MAX_TIME);
    if (m->snap.stop_time_defined && t_end > m->snap.stop_time + time_tolerance(m->snap.stop_time))
        FAIL("%s: step to %.12g passes the stop time %.12g", fn, t_end, m->snap.stop_time);
    /* the outputs before the step are not needed: the step starts from the state and the inputs set,
     * and the outputs at t_end are computed below (a zero step computes them for the new inputs) */
    if (H == 0.0) {
        CALL(ensure_outputs(m, fn));
        goto END;
    }
    /* equal sub-steps no longer than the model's internal step, ending exactly at t_end;
     * the count is bounded while still a double, so no huge value is converted to long */
    hmax = model_max_step(m);
    n_steps = (hmax > 0.0) ? ceil(H / hmax - 1e-9) : 1.0;
    if (!(n_steps <= (double)GLUE_MAX_SUBSTEPS))
        FAIL("%s: a step of %g s needs %g internal steps of at most %g s, more than %ld: use shorter communication "
             "steps", fn, H, n_steps, hmax, GLUE_MAX_SUBSTEPS);
    n = n_steps < 1.0 ? 1 : (long)n_steps;
    h = H / (double)n;
    for (k = 0; k < n; ++k) {
        fmi2Status sk;
        m->snap.time = t0 + (double)k * h;
        sk = model_step(m, h);
        if (sk > status) status = sk;
        if (status > fmi2Warning) {
            glue_log(m, status, LOG_STATUS_ERROR, "%s: the model failed at t = %.9g", fn, m->snap.time);
            goto END;
        }
    }
    m->snap.time = t_end;
    CALL(compute_outputs(m, fn));
    END_CALL;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    BEGIN_CALL(ST_ANY);
    FAIL("%s: doStep always completes synchronously", fn);
    END_CALL;
}

/* No asynchronous steps: every status query but the last successful time has nothing to report. */

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    BEGIN_CALL(ST_STEP_DONE | ST_TERMINATED);
    (void)s;
    ARG_NOT_NULL(value);
    *value = fmi2OK;
    status = fmi2Discard;
    END_CALL;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    BEGIN_CALL(ST_STEP_DONE | ST_TERMINATED);
    ARG_NOT_NULL(value);
    if (s == fmi2LastSuccessfulTime) *value = m->snap.time;
    else status = fmi2Discard;
    END_CALL;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    BEGIN_CALL(ST_STEP_DONE | ST_TERMINATED);
    (void)s;
    ARG_NOT_NULL(value);
    status = fmi2Discard;
    END_CALL;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    BEGIN_CALL(ST_STEP_DONE | ST_TERMINATED);
    (void)s;
    ARG_NOT_NULL(value);
    status = fmi2Discard;
    END_CALL;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    BEGIN_CALL(ST_STEP_DONE | ST_TERMINATED);
    (void)s;
    ARG_NOT_NULL(value);
    status = fmi2Discard;
    END_CALL;
}
