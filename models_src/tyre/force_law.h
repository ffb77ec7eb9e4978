/* Force law of the tyre FMU: a pure function from the contact state to the contact forces
 * (compare Chrono's CalcFxyMz).  Magic Formula Pac2002 (pure slip without shifts, combined by
 * the cosine weighting functions) or Burckhardt's eq. (3) on the resultant slip.  Pure C, no
 * FMI: tests/test_tyre_force_law.py compiles this file alone and calls it through ctypes. */
#ifndef TYRE_FORCE_LAW_H
#define TYRE_FORCE_LAW_H

#include <stddef.h>

#include "tyre_api.h"

/* Parameters; names as in the TIR file (PCX1 -> pcx1) and the variable table. */
typedef struct {
    int law;                    /* 0: Magic Formula; 1: Burckhardt */
    double fz_nominal;          /* N, Fz0' = FNOMIN * LFZO */
    double unloaded_radius;     /* m, R0 (pneumatic trail) */
    /* Magic Formula, longitudinal */
    double pcx1, pdx1, pdx2, pex1, pex2, pex3, pkx1, pkx2, pkx3;
    /* lateral */
    double pcy1, pdy1, pdy2, pey1, pey2, pky1, pky2;
    /* combined slip */
    double rbx1, rbx2, rcx1, rby1, rby2, rcy1;
    /* pneumatic trail */
    double qbz1, qcz1, qdz1;
    /* Burckhardt: C1..C4 (eq. 3) and the relative friction loss per unit relative load rise */
    double c1, c2, c3, c4, load_sensitivity;
} ForceLawParams;

/* Burckhardt C1, C2, C3 of a surface 1..7 (asphalt dry, asphalt wet, concrete dry,
 * cobblestone dry, cobblestone wet, snow, ice; Kiencke & Nielsen).  Returns 0, or -1 for
 * another surface number. */
TYRE_API int force_law_burckhardt_surface(int surface, double *c1, double *c2, double *c3);

typedef struct {
    double fx;          /* N, longitudinal force on the tyre, + forward */
    double fy;          /* N, lateral force, + left */
    double mz;          /* N m, aligning moment about the road normal (pneumatic trail times fy) */
    double slip_slope;  /* N, -dfx/dslip at this point (the local longitudinal slip stiffness;
                           Kx at zero slip, 0 at the peak, < 0 beyond it) */
    double slip_stiffness; /* N, Kx at zero slip for this load and friction (force_law_slip_stiffness) */
} ForceLawOutput;

/* Contact forces from the normal load fz [N], longitudinal slip (eq. 1, + braking),
 * tan(slip angle) (ISO, + when the contact slides to the left), the speed of the contact
 * [m/s] (Burckhardt's C4 term) and the friction scale.  fz <= 0 gives zero forces. */
TYRE_API void force_law(const ForceLawParams *p, double fz, double slip, double tan_alpha, double speed,
                        double mu_scale, ForceLawOutput *out);

/* Longitudinal slip stiffness dFx/d(kappa) at zero slip [N] (Magic Formula Kx; Burckhardt
 * C1*C2*Fz with its load and friction factors), kappa = -slip. */
TYRE_API double force_law_slip_stiffness(const ForceLawParams *p, double fz, double mu_scale);

/* sizeof(ForceLawParams), so a caller through an FFI can check its copy of the layout. */
TYRE_API size_t force_law_params_size(void);

#endif
