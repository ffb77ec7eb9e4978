/* Road profile and cam enveloping of the tyre FMU (see road.h). */
#include "road.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define BLOCK 8                   /* nodes per block of the enveloping search */
#define BRACKET_MAX 32            /* most candidates searched between two grid points; more: the full search */
#define NO_SUPPORT ((size_t)-1)   /* the cam rests on a window end or a flat extension */

/* Where the cam rests, as a code in the order of position along the road: 2i on node i, 2i + 1
 * tangent to segment i (between nodes i and i + 1); NO_SUPPORT on a window end or a flat extension.
 * The grid stores code + 1, so that 0 (calloc) is "not found yet". */
typedef size_t CamSupport;

struct Road {
    double ae, be, ce;            /* cam shape the segment tables were prepared for (-1: none yet) */
    size_t n;                     /* nodes */
    double *x, *z, *mu;           /* node position, height, friction scale */
    double *slope, *ustar, *estar;/* per segment: slope; cam offset where the cam is tangent to it; cam height there */
    size_t nblock;                /* blocks of BLOCK nodes: block k holds nodes and segments kB .. kB+B-1 */
    double *zmax;                 /* per block: highest node, including the first node of the next block */
    double ztop;                  /* highest node of the profile */
    /* cam support grid (road_cam_height_grid) for the cam shape above: grid point k at
     * grid_x0 + k grid_dx, each cam window inside the profile; filled on demand */
    double grid_x0, grid_dx;
    size_t grid_n;                /* grid points; 0: no grid (profile shorter than the cam, or no memory) */
    CamSupport *grid;
    size_t hint;                  /* segment of the last road_point_near */
};

void road_free(Road *r) {
    if (!r) return;
    free(r->x); free(r->z); free(r->mu); free(r->slope); free(r->ustar); free(r->estar); free(r->zmax);
    free(r->grid);
    free(r);
}

size_t road_points(const Road *r) { return r ? r->n : 0; }
double road_x_first(const Road *r) { return r && r->n ? r->x[0] : 0.0; }
double road_x_last(const Road *r) { return r && r->n ? r->x[r->n - 1] : 0.0; }

/* ------------------------------------------------------------------ file */

static int is_separator(char c) { return c == ' ' || c == '\t' || c == ',' || c == ';' || c == '\r' || c == '\n'; }

/* Parse one data line into up to 3 numbers.  Returns the count (4: more than 3), or -1 if
 * something that is not a number is on the line. */
static int parse_numbers(char *line, double out[3]) {
    int n = 0;
    char *p = line;
    for (;;) {
        char *end;
        double x;
        while (is_separator(*p)) ++p;
        if (*p == '\0' || *p == '#') return n;
        x = strtod(p, &end);
        if (end == p) return -1;
        if (n == 3) return 4;
        out[n++] = x;
        p = end;
        if (*p && !(is_separator(*p) || *p == '#')) return -1;
    }
}

static int grow(double **a, size_t cap) {
    double *p = (double *)realloc(*a, cap * sizeof **a);
    if (!p) return 0;
    *a = p;
    return 1;
}

int road_load(const char *path, Road **out, char *msg, size_t msg_size) {
    char line[4096];
    FILE *f;
    Road *r;
    size_t cap = 0, i;
    long lineno = 0;
    int ncols = 0;
    *out = NULL;
    f = fopen(path, "r");
    if (!f) {
        snprintf(msg, msg_size, "cannot open");
        return -1;
    }
    r = (Road *)calloc(1, sizeof *r);
    if (!r) { fclose(f); snprintf(msg, msg_size, "out of memory"); return -1; }
    while (fgets(line, sizeof line, f)) {
        double val[3];
        int k;
        ++lineno;
        if (!strchr(line, '\n') && !feof(f)) {
            snprintf(msg, msg_size, "line %ld: longer than %d characters", lineno, (int)sizeof line - 2);
            goto fail;
        }
        k = parse_numbers(line, val);
        if (k == 0) continue; /* blank or comment */
        if (k < 0 || k == 1 || k > 3) {
            line[strcspn(line, "\r\n")] = '\0';
            snprintf(msg, msg_size, "line %ld: expected 2 or 3 numbers (x [m], z [m], optional friction scale), got '%.60s'",
                     lineno, line);
            goto fail;
        }
        if (ncols == 0) ncols = k;
        if (k != ncols) {
            snprintf(msg, msg_size, "line %ld: %d columns, but the first data line has %d", lineno, k, ncols);
            goto fail;
        }
        if (!isfinite(val[0]) || !isfinite(val[1]) || (k == 3 && !(isfinite(val[2]) && val[2] >= 0.0))) {
            snprintf(msg, msg_size, "line %ld: values must be finite and the friction scale >= 0", lineno);
            goto fail;
        }
        if (r->n > 0 && !(val[0] > r->x[r->n - 1])) {
            snprintf(msg, msg_size, "line %ld: x = %g m is not greater than the previous x = %g m (x must increase strictly)",
                     lineno, val[0], r->x[r->n - 1]);
            goto fail;
        }
        if (r->n == cap) {
            cap = cap ? 2 * cap : 1024;
            if (!grow(&r->x, cap) || !grow(&r->z, cap) || !grow(&r->mu, cap)) {
                snprintf(msg, msg_size, "out of memory at line %ld", lineno);
                goto fail;
            }
        }
        r->x[r->n] = val[0];
        r->z[r->n] = val[1];
        r->mu[r->n] = (k == 3) ? val[2] : 1.0;
        r->n++;
    }
    if (ferror(f)) {
        snprintf(msg, msg_size, "read error after line %ld", lineno);
        goto fail;
    }
    fclose(f);
    f = NULL;
    if (r->n == 0) {
        snprintf(msg, msg_size, "no data lines (expected lines 'x z [friction]')");
        goto fail;
    }
    {
        const size_t ns = r->n > 1 ? r->n - 1 : 1;
        r->slope = (double *)calloc(ns, sizeof(double));
        r->ustar = (double *)calloc(ns, sizeof(double));
        r->estar = (double *)calloc(ns, sizeof(double));
        if (!r->slope || !r->ustar || !r->estar) {
            snprintf(msg, msg_size, "out of memory");
            goto fail;
        }
        for (i = 0; i + 1 < r->n; ++i) r->slope[i] = (r->z[i + 1] - r->z[i]) / (r->x[i + 1] - r->x[i]);
        r->nblock = (r->n + BLOCK - 1) / BLOCK;
        r->zmax = (double *)malloc(r->nblock * sizeof(double));
        if (!r->zmax) {
            snprintf(msg, msg_size, "out of memory");
            goto fail;
        }
        r->ztop = r->z[0];
        for (i = 0; i < r->nblock; ++i) {
            size_t j, last = (i + 1) * BLOCK < r->n ? (i + 1) * BLOCK : r->n - 1;
            r->zmax[i] = r->z[i * BLOCK];
            for (j = i * BLOCK + 1; j <= last; ++j)
                if (r->z[j] > r->zmax[i]) r->zmax[i] = r->z[j];
            if (r->zmax[i] > r->ztop) r->ztop = r->zmax[i];
        }
    }
    r->ae = r->be = r->ce = -1.0; /* cam tables not prepared yet */
    snprintf(msg, msg_size, "%lu points from x = %g to %g m", (unsigned long)r->n, r->x[0], r->x[r->n - 1]);
    *out = r;
    return 0;
fail:
    if (f) fclose(f);
    road_free(r);
    return -1;
}

/* ------------------------------------------------------------------ lookup */

/* Index i of the segment [x_i, x_i+1] holding x (requires n >= 2 and x_0 <= x < x_n-1). */
static size_t road_segment(const Road *r, double x) {
    size_t lo = 0, hi = r->n - 1;
    while (hi - lo > 1) {
        const size_t mid = (lo + hi) / 2;
        if (r->x[mid] <= x) lo = mid; else hi = mid;
    }
    return lo;
}

/* Height, slope, friction at x in segment i (x_i <= x < x_i+1). */
static void segment_point(const Road *r, size_t i, double x, double *z, double *slope, double *mu) {
    const double f = (x - r->x[i]) / (r->x[i + 1] - r->x[i]);
    *z = r->z[i] + f * (r->z[i + 1] - r->z[i]);
    *slope = r->slope[i];
    *mu = r->mu[i] + f * (r->mu[i + 1] - r->mu[i]);
}

/* Beyond the ends, a one-node profile or no profile: 1 and the flat value; else 0. */
static int flat_point(const Road *r, double x, double *z, double *slope, double *mu) {
    if (!r) { *z = 0.0; *slope = 0.0; *mu = 1.0; return 1; }
    if (x <= r->x[0] || r->n == 1) { *z = r->z[0]; *slope = 0.0; *mu = r->mu[0]; return 1; }
    if (x >= r->x[r->n - 1]) { *z = r->z[r->n - 1]; *slope = 0.0; *mu = r->mu[r->n - 1]; return 1; }
    return 0;
}

void road_point(const Road *r, double x, double *z, double *slope, double *mu) {
    if (flat_point(r, x, z, slope, mu)) return;
    segment_point(r, road_segment(r, x), x, z, slope, mu);
}

void road_point_near(Road *r, double x, double *z, double *slope, double *mu) {
    size_t i;
    if (flat_point(r, x, z, slope, mu)) return;
    i = r->hint; /* the same segment, or the next one or the previous one, as a wheel rolls on */
    if (!(i + 1 < r->n && r->x[i] <= x && x < r->x[i + 1])) {
        if (i + 2 < r->n && r->x[i + 1] <= x && x < r->x[i + 2]) ++i;
        else if (i >= 1 && i < r->n && r->x[i - 1] <= x && x < r->x[i]) --i;
        else i = road_segment(r, x);
        r->hint = i;
    }
    segment_point(r, i, x, z, slope, mu);
}

/* ------------------------------------------------------------------ cam enveloping */

/* Lower contour of the cam: height above its lowest point at offset u. */
static double cam_shape(double u, double ae, double be, double ce) {
    double t = fabs(u) / ae;
    if (t >= 1.0) return be;
    if (ce == 2.0) return be * (1.0 - sqrt(1.0 - t * t));
    return be * (1.0 - pow(1.0 - pow(t, ce), 1.0 / ce));
}

/* dE/du of the contour (|u| < ae). */
static double cam_slope(double u, double ae, double be, double ce) {
    const double t = fabs(u) / ae;
    double g;
    if (t >= 1.0) return 0.0; /* a node exactly at the window end: the end candidate carries the slope */
    if (ce == 2.0) g = t / sqrt(1.0 - t * t);
    else g = pow(t, ce - 1.0) * pow(1.0 - pow(t, ce), 1.0 / ce - 1.0);
    return (u > 0.0 ? g : -g) * be / ae;
}

/* Offset u at which the cam contour has slope s (E'(u) = s): where a cam rests on a straight piece. */
static double cam_tangent(double s, double ae, double be, double ce) {
    const double k = fabs(s) * ae / be;
    double t, lo = 0.0, hi = 1.0;
    int i;
    if (s == 0.0) return 0.0;
    if (ce == 2.0) {
        t = k / sqrt(1.0 + k * k);
    } else {
        /* E'(t)*ae/be = t^(c-1) (1 - t^c)^(1/c - 1) rises monotonically from 0 to infinity on [0, 1) */
        for (i = 0; i < 100; ++i) {
            const double mid = 0.5 * (lo + hi);
            const double g = pow(mid, ce - 1.0) * pow(1.0 - pow(mid, ce), 1.0 / ce - 1.0);
            if (g < k) lo = mid; else hi = mid;
        }
        t = 0.5 * (lo + hi);
    }
    return (s > 0.0 ? t : -t) * ae;
}

/* The support grid of the cam shape just prepared: spacing the mean node spacing (a cell then
 * spans about one segment, so its bracket holds one or two nodes), grid points wherever the
 * whole window lies inside the profile.  calloc'ed: only the pages of visited cells become
 * resident; the size is that of the profile (one CamSupport per node), not of the run. */
static void make_grid(Road *r) {
    free(r->grid);
    r->grid = NULL;
    r->grid_n = 0;
    if (r->n < 2) return;
    r->grid_dx = (r->x[r->n - 1] - r->x[0]) / (double)(r->n - 1);
    r->grid_x0 = r->x[0] + r->ae;
    if (r->x[r->n - 1] - r->ae - r->grid_x0 < 2.0 * r->grid_dx) return;
    r->grid_n = (size_t)((r->x[r->n - 1] - r->ae - r->grid_x0) / r->grid_dx);
    r->grid = (CamSupport *)calloc(r->grid_n, sizeof *r->grid);
    if (!r->grid) r->grid_n = 0; /* no memory: the full search everywhere, same results */
}

void road_set_cam(Road *r, double ae, double be, double ce) {
    size_t i;
    if (r->ae == ae && r->be == be && r->ce == ce) return;
    for (i = 0; i + 1 < r->n; ++i) {
        r->ustar[i] = cam_tangent(r->slope[i], ae, be, ce);
        r->estar[i] = cam_shape(r->ustar[i], ae, be, ce);
    }
    r->ae = ae; r->be = be; r->ce = ce;
    make_grid(r);
}

/* A lower bound of the contour without a root: be t^c / c <= E (Bernoulli: (1 - y)^(1/c) <= 1 - y/c). */
static double cam_lower(const Road *r, double u) {
    const double t = u / r->ae;
    return r->ce == 2.0 ? 0.5 * r->be * t * t : r->be * pow(fabs(t), r->ce) / r->ce;
}

typedef struct {
    double xc, lo, hi;  /* cam centre and window */
    double best, dbest; /* highest resting height so far and dh/dxc there */
    CamSupport support; /* where the cam rests */
} CamSearch;

/* The cam on node i (a convex corner: its height moves with the cam contour). */
static inline void cam_node_candidate(const Road *r, size_t i, CamSearch *c) {
    const double u = r->x[i] - c->xc;
    if (r->x[i] > c->lo && r->x[i] < c->hi && r->z[i] - cam_lower(r, u) > c->best) {
        const double h = r->z[i] - cam_shape(u, r->ae, r->be, r->ce);
        if (h > c->best) { c->best = h; c->dbest = cam_slope(u, r->ae, r->be, r->ce); c->support = 2 * i; }
    }
}

/* The cam tangent to segment i, if the tangent point lies inside it. */
static inline void cam_tangent_candidate(const Road *r, size_t i, CamSearch *c) {
    const double xs = c->xc + r->ustar[i];
    if (xs > r->x[i] && xs < r->x[i + 1] && xs > c->lo && xs < c->hi) {
        const double h = r->z[i] + r->slope[i] * (xs - r->x[i]) - r->estar[i];
        if (h > c->best) { c->best = h; c->dbest = r->slope[i]; c->support = 2 * i + 1; }
    }
}

/* The candidates of nodes first .. end-1 and of the segments starting there. */
static void cam_nodes(const Road *r, size_t first, size_t end, CamSearch *c) {
    size_t i;
    for (i = first; i < end; ++i) {
        cam_node_candidate(r, i, c);
        if (i + 1 < r->n) cam_tangent_candidate(r, i, c);
    }
}

/* Visit block k (nodes kB .. kB+B-1) unless it cannot hold a higher resting point: its highest
 * node minus the cam contour at the block's nearest point to the centre bounds every candidate
 * in it.  Returns 0 once the block lies outside the window (the search in that direction ends). */
static int cam_visit(const Road *r, size_t k, CamSearch *c) {
    const size_t first = k * BLOCK, last = first + BLOCK < r->n ? first + BLOCK : r->n - 1;
    const double x0 = r->x[first], x1 = r->x[last];
    double d;
    if (x0 >= c->hi || x1 <= c->lo) return 0;
    d = c->xc < x0 ? x0 - c->xc : (c->xc > x1 ? c->xc - x1 : 0.0);
    if (r->zmax[k] - cam_lower(r, d) > c->best) cam_nodes(r, first, first + BLOCK < r->n ? first + BLOCK : r->n, c);
    return 1;
}

static inline void cam_start(const Road *r, double xc, CamSearch *c) {
    c->xc = xc; c->lo = xc - r->ae; c->hi = xc + r->ae;
    c->best = -HUGE_VAL; c->dbest = 0.0;
    c->support = NO_SUPPORT;
}

/* The window ends: the cam's widest points, be above its lowest (only on a road that rises by be). */
static void cam_window_ends(const Road *r, CamSearch *c) {
    double z, s, mu;
    if (!(r->ztop - r->be > c->best)) return;
    road_point(r, c->lo, &z, &s, &mu);
    if (z - r->be > c->best) { c->best = z - r->be; c->dbest = s; c->support = NO_SUPPORT; }
    road_point(r, c->hi, &z, &s, &mu);
    if (z - r->be > c->best) { c->best = z - r->be; c->dbest = s; c->support = NO_SUPPORT; }
}

/* z is piecewise linear and E convex, so on each linear piece the maximum of z(xc + u) - E(u)
 * lies at a piece end, a window end or where the cam is tangent to the piece (precomputed per
 * segment): the result is exact.  The blocks are searched outward from the centre, where the
 * contour is lowest, so that the bound skips most of the window. */
static void cam_search(const Road *r, double xc, CamSearch *c) {
    cam_start(r, xc, c);
    /* flat extensions beyond the ends: the cam rests with its lowest point on them */
    if (xc < r->x[0] && r->z[0] > c->best) { c->best = r->z[0]; c->dbest = 0.0; }
    if (xc > r->x[r->n - 1] && r->z[r->n - 1] > c->best) { c->best = r->z[r->n - 1]; c->dbest = 0.0; }
    if (c->hi > r->x[0] && c->lo < r->x[r->n - 1]) {
        const double xs = xc < r->x[0] ? r->x[0] : (xc > r->x[r->n - 1] ? r->x[r->n - 1] : xc);
        const size_t kc = (r->n >= 2 ? road_segment(r, xs < r->x[r->n - 1] ? xs : r->x[r->n - 2]) : 0) / BLOCK;
        size_t k;
        cam_visit(r, kc, c);
        for (k = kc + 1; k < r->nblock && cam_visit(r, k, c); ++k) {}
        for (k = kc; k > 0 && cam_visit(r, k - 1, c); --k) {}
    }
    cam_window_ends(r, c);
}

void road_cam_height(const Road *r, double xc, double *h, double *dh) {
    CamSearch c;
    cam_search(r, xc, &c);
    *h = c.best;
    *dh = c.dbest;
}

/* Support at grid point k, found by the full search on first use. */
static inline CamSupport grid_support(Road *r, size_t k) {
    CamSupport *g = &r->grid[k];
    if (*g == 0) {
        CamSearch c;
        cam_search(r, r->grid_x0 + (double)k * r->grid_dx, &c);
        *g = c.support == NO_SUPPORT ? NO_SUPPORT : c.support + 1;
    }
    return *g == NO_SUPPORT ? NO_SUPPORT : *g - 1;
}

/* The resting point moves forward monotonically with the cam centre: F(p, xc) = z(p) - E(p - xc)
 * is supermodular (E convex) on windows that move with xc, so by Topkis' theorem the set of
 * maximisers rises with xc, and for a <= xc <= b one maximiser at xc lies between any maximisers
 * at a and at b.  The candidates between the resting points at the two grid points around xc
 * therefore hold the maximum: the same candidates, computed alike, as in the full search. */
void road_cam_height_grid(Road *r, double xc, double *h, double *dh) {
    if (r->grid_n > 0 && xc >= r->grid_x0) {
        const size_t k = (size_t)((xc - r->grid_x0) / r->grid_dx);
        const double a = r->grid_x0 + (double)k * r->grid_dx, b = r->grid_x0 + (double)(k + 1) * r->grid_dx;
        if (k + 1 < r->grid_n && a <= xc && xc <= b) {
            const CamSupport sa = grid_support(r, k), sb = grid_support(r, k + 1);
            if (sa != NO_SUPPORT && sb != NO_SUPPORT) {
                const CamSupport lo = sa < sb ? sa : sb, hi = sa < sb ? sb : sa;
                /* nodes n0 .. n1-1 and tangents to segments s0 .. s1-1 lie between the two */
                const size_t n0 = (lo + 1) / 2, n1 = hi / 2 + 1, s0 = lo / 2, s1 = (hi + 1) / 2;
                if ((n1 - n0) + (s1 - s0) <= BRACKET_MAX) {
                    CamSearch c;
                    size_t i;
                    cam_start(r, xc, &c);
                    for (i = s0; i < s1; ++i) cam_tangent_candidate(r, i, &c);
                    for (i = n0; i < n1; ++i) cam_node_candidate(r, i, &c);
                    if (c.support != NO_SUPPORT && !(r->ztop - r->be > c.best)) {
                        *h = c.best;
                        *dh = c.dbest;
                        return;
                    }
                }
            }
        }
    }
    road_cam_height(r, xc, h, dh); /* near the ends, a rise of the cam's height, a wide bracket */
}
