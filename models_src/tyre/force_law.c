/* Force law of the tyre FMU (see force_law.h). */
#include "force_law.h"

#include <math.h>

/* Burckhardt coefficient sets C1, C2, C3 (Kiencke & Nielsen, models_src/SOURCES.md "Tyre"), surface 1..7 */
static const double burckhardt_sets[7][3] = {
    { 1.2801, 23.99, 0.52 },    /* asphalt dry */
    { 0.857, 33.822, 0.347 },   /* asphalt wet */
    { 1.1973, 25.168, 0.5373 }, /* concrete dry */
    { 1.3713, 6.4565, 0.6691 }, /* cobblestone dry */
    { 0.4004, 33.708, 0.1204 }, /* cobblestone wet */
    { 0.1946, 94.129, 0.0646 }, /* snow */
    { 0.05, 306.39, 0.0 }       /* ice */
};

int force_law_burckhardt_surface(int surface, double *c1, double *c2, double *c3) {
    if (surface < 1 || surface > 7) return -1;
    *c1 = burckhardt_sets[surface - 1][0];
    *c2 = burckhardt_sets[surface - 1][1];
    *c3 = burckhardt_sets[surface - 1][2];
    return 0;
}

size_t force_law_params_size(void) { return sizeof(ForceLawParams); }

/* Burckhardt: friction falls with load (section 1.1.3, Gillespie), never below a tenth */
static double burckhardt_load_factor(const ForceLawParams *p, double dfz) {
    const double load = 1.0 - p->load_sensitivity * dfz;
    return load < 0.1 ? 0.1 : load;
}

double force_law_slip_stiffness(const ForceLawParams *p, double fz, double mu_scale) {
    const double dfz = (fz - p->fz_nominal) / p->fz_nominal;
    if (fz <= 0.0) return 0.0;
    if (p->law == 1) return (p->c1 * p->c2 - p->c3) * mu_scale * burckhardt_load_factor(p, dfz) * fz;
    return fz * (p->pkx1 + p->pkx2 * dfz) * exp(p->pkx3 * dfz);
}

void force_law(const ForceLawParams *p, double fz, double slip, double tan_alpha, double speed, double mu_scale,
               ForceLawOutput *out) {
    const double fz0 = p->fz_nominal;
    const double dfz = (fz - fz0) / fz0;
    out->fx = 0.0; out->fy = 0.0; out->mz = 0.0; out->slip_slope = 0.0; out->slip_stiffness = 0.0;
    if (fz <= 0.0) return;
    if (p->law == 1) {
        /* Burckhardt (eq. 3) on the resultant slip, force along the sliding direction */
        const double sr = sqrt(slip * slip + tan_alpha * tan_alpha);
        const double scale = mu_scale * burckhardt_load_factor(p, dfz);
        double se, e2, e4, base, mu, dmu;
        out->slip_stiffness = force_law_slip_stiffness(p, fz, mu_scale);
        if (sr < 1e-12) {
            out->slip_slope = out->slip_stiffness;
            return;
        }
        se = sr < 1.0 ? sr : 1.0; /* the law is defined for slip 0..1; a locked wheel slides at 1 */
        e2 = exp(-p->c2 * se);
        e4 = exp(-p->c4 * se * speed);
        base = p->c1 * (1.0 - e2) - p->c3 * se;
        mu = base * e4 * scale;
        dmu = sr < 1.0 ? ((p->c1 * p->c2 * e2 - p->c3) - p->c4 * speed * base) * e4 * scale : 0.0;
        if (mu < 0.0) { mu = 0.0; dmu = 0.0; }
        out->fx = -mu * fz * slip / sr;
        out->fy = -mu * fz * tan_alpha / sr;
        out->slip_slope = fz * (dmu * slip * slip / (sr * sr) + mu * tan_alpha * tan_alpha / (sr * sr * sr));
    } else {
        /* Magic Formula, Pac2002 pure slip without shifts, combined by the cosine weighting functions
         * (cos(atan x) written as 1/sqrt(1 + x^2)) */
        const double kappa = -slip, alpha = tan_alpha;
        const double cx = p->pcx1, cy = p->pcy1;
        double mux = (p->pdx1 + p->pdx2 * dfz) * mu_scale, muy = (p->pdy1 + p->pdy2 * dfz) * mu_scale;
        double dx, ex, kx, bx, bk, phi, ax, fx0, dfx0, dy, ey, ky, by, ba, fy0, q, cq, bxa, w, axa, gxa, dgxa, byk, gyk;
        if (mux < 0.0) mux = 0.0;
        if (muy < 0.0) muy = 0.0;
        dx = mux * fz;
        ex = p->pex1 + p->pex2 * dfz + p->pex3 * dfz * dfz;
        if (ex > 1.0) ex = 1.0;
        kx = fz * (p->pkx1 + p->pkx2 * dfz) * exp(p->pkx3 * dfz); /* as force_law_slip_stiffness */
        out->slip_stiffness = kx;
        bx = (dx > 0.0) ? kx / (cx * dx) : 0.0;
        bk = bx * kappa;
        phi = bk - ex * (bk - atan(bk));
        ax = cx * atan(phi);
        fx0 = dx * sin(ax);
        dfx0 = dx * cos(ax) * cx / (1.0 + phi * phi) * bx * (1.0 - ex + ex / (1.0 + bk * bk));
        dy = muy * fz;
        ey = p->pey1 + p->pey2 * dfz;
        if (ey > 1.0) ey = 1.0;
        {   /* Ky = PKY1 Fz0 sin(2 atan(Fz / (PKY2 Fz0))), written with sin(2 atan r) = 2r / (1 + r^2) */
            const double rk = fz / (p->pky2 * fz0);
            ky = p->pky1 * fz0 * 2.0 * rk / (1.0 + rk * rk);
        }
        by = (dy > 0.0) ? ky / (cy * dy) : 0.0;
        ba = by * alpha;
        fy0 = -dy * sin(cy * atan(ba - ey * (ba - atan(ba))));
        q = p->rbx2 * kappa;
        cq = 1.0 / sqrt(1.0 + q * q);
        bxa = p->rbx1 * cq;
        w = bxa * alpha;
        axa = p->rcx1 * atan(w);
        gxa = cos(axa);
        /* d gxa / d kappa through bxa(kappa); zero without a slip angle */
        dgxa = alpha != 0.0 ? sin(axa) * p->rcx1 / (1.0 + w * w) * alpha * p->rbx1 * p->rbx2 * q * cq * cq * cq : 0.0;
        byk = p->rby1 / sqrt(1.0 + p->rby2 * alpha * p->rby2 * alpha);
        gyk = cos(p->rcy1 * atan(byk * kappa));
        out->fx = gxa * fx0;
        out->fy = gyk * fy0;
        out->slip_slope = gxa * dfx0 + fx0 * dgxa; /* -dfx/dslip = dfx/dkappa */
    }
    {
        /* aligning moment: pneumatic trail t = QDZ1 R0 (Fz/Fz0) cos(QCZ1 atan(QBZ1 alpha*)) behind the contact
         * centre, with Pac2002's alpha* = tan(alpha) (as the lateral force) */
        const double trail = p->qdz1 * p->unloaded_radius * (fz / fz0) * cos(p->qcz1 * atan(p->qbz1 * tan_alpha));
        out->mz = -trail * out->fy;
    }
}
