/* Wheel-speed signal processing of the ABS controllers (bosch_ecu, slip_pid_ecu,
 * sliding_mode_ecu): equations 5, 18, 1 and 7 (see abs_signal.h). */
#include <math.h>
#include <stdio.h>
#include "abs_signal.h"

#define ABS_PI 3.14159265358979323846

int abs_config_error(const AbsSignalConfig *sc, const AbsSpeedConfig *pc, char *msg, size_t n) {
    if (!(sc->filter_beta > 0.0)) {
        snprintf(msg, n, "parameter filter_beta = %g: must be in (0, 1] (0 would freeze the filtered speed)",
                 sc->filter_beta);
        return 1;
    }
    if (pc->decel_initial > pc->decel_max) {
        snprintf(msg, n, "parameter decel_initial = %g m/s2: must be in [0, decel_max = %g m/s2]", pc->decel_initial,
                 pc->decel_max);
        return 1;
    }
    return 0;
}

void abs_wheel_signal(AbsWheelSignal *w, const AbsSignalConfig *c, double volts, long long k) {
    const int n = c->accel_window;
    const double f = volts / c->ws_voltage_full_scale * c->ws_frequency_full_scale; /* tooth frequency */
    const double omega = 2.0 * ABS_PI * f / (double)c->exciter_teeth;
    int back;
    w->speed_raw = omega;
    /* equation 5 with the bracket where Liu et al. put it: yf_i = b y_i + (1 - b) yf_(i-1);
     * the first sample starts the filter at its own value (no start-up transient) */
    w->speed_filtered = (k == 0) ? omega : c->filter_beta * omega + (1.0 - c->filter_beta) * w->speed_filtered;
    w->ring_head = (k == 0) ? 0 : (w->ring_head + 1) % ABS_RING_SIZE;
    w->ring[w->ring_head] = w->speed_filtered;
    /* equation 18 over N samples; until N samples exist, over all samples taken so far */
    back = (k < (long long)n) ? (int)k : n;
    if (back == 0) {
        w->accel = 0.0;
    } else {
        const double old = w->ring[(w->ring_head - back + ABS_RING_SIZE) % ABS_RING_SIZE];
        w->accel = (w->speed_filtered - old) / ((double)back * c->sample_time) * c->effective_radius;
    }
}

double abs_slip(double v_vehicle, double v_wheel, double slip_min_speed) {
    return (v_vehicle > slip_min_speed) ? (v_vehicle - v_wheel) / v_vehicle : 0.0;
}

void abs_estimate_speed(AbsSpeedEstimator *e, const AbsSpeedConfig *c, double v_wheel, double tk, long long k,
                        int abs_active) {
    if (k == 0) {
        e->v_estimate = v_wheel; /* no braking assumed at the start: equation 6 */
    } else if (e->v_estimate > v_wheel) {
        /* dv/dt = -R_d sign(v - v_w); the estimate never falls below the wheel speed */
        e->v_estimate -= e->decel * c->sample_time;
        if (e->v_estimate < v_wheel) e->v_estimate = v_wheel;
    } else {
        e->v_estimate = v_wheel;
    }
    /* R_d is re-estimated at wheel-speed peaks (where the wheel runs close to the vehicle)
     * as the slope from the start point to the current peak, which is less noise-prone */
    if (k == 0) {
        e->peak_seeking = 0;
        e->valley_speed = v_wheel;
    } else if (e->peak_seeking) {
        if (v_wheel > e->peak_speed) {
            e->peak_speed = v_wheel;
            e->peak_time = tk;
        } else if (v_wheel < e->peak_speed - c->peak_hysteresis) {
            if (abs_active && e->peak_time > e->start_time) {
                double rd = (e->start_speed - e->peak_speed) / (e->peak_time - e->start_time);
                if (rd < 0.0) rd = 0.0;
                if (rd > c->decel_max) rd = c->decel_max; /* deceleration cannot exceed mu g, mu <= 1 */
                e->decel = rd;
            }
            e->peak_seeking = 0;
            e->valley_speed = v_wheel;
        }
    } else {
        if (v_wheel < e->valley_speed) {
            e->valley_speed = v_wheel;
        } else if (v_wheel > e->valley_speed + c->peak_hysteresis) {
            e->peak_seeking = 1;
            e->peak_speed = v_wheel;
            e->peak_time = tk;
        }
    }
    if (!abs_active) {
        /* no ABS event: the start point moves along; the first peak counted follows the first dip */
        e->start_time = tk;
        e->start_speed = e->v_estimate;
        e->decel = c->decel_initial;
        e->peak_seeking = 0;
        e->valley_speed = v_wheel;
    }
}
