"""slip_pid_ecu FMU: the PI(D) slip regulator, its anti-windup and its valve PWM.

References, all independent of the C code:
- the signal chain (equations 5, 18, 1) against scipy.signal.lfilter and numpy slicing;
- the closed slip loop on a linearised wheel + tyre model (spin inertia, slip stiffness with a
  relaxation lag) against a python-control interconnection of the same discrete blocks;
- the back-calculation anti-windup against the fixed point and the geometric rate of its
  recursion, solved by hand;
- Table 4 for every controller mode, the activation and the end of ABS.
The pressure servo and the valve PWM, shared with sliding_mode_ecu, are tested there.
The timing convention is that of bosch_ecu: sample k (at k * 1 ms) uses the inputs of the step
that starts there and shows at the end of that step (row k + 1 of simulate_single).
"""
from __future__ import annotations

import control
import numpy as np
import pytest
from scipy.signal import lfilter

from master.paths import fmu_dir
from master.execution.fmi import FMU, FMUError, simulate_single

FMU_DIR = fmu_dir()

FMU_PATH = FMU_DIR / "slip_pid_ecu.fmu"
TS = 1e-3
R, J, KT = 0.38, 2.9, 2.25e-4          # the FMU defaults: effective radius, wheel inertia, torque/pressure
TEETH, F_FULL, V_FULL = 60, 1000.0, 3.2
BETA, N_WIN = 0.3, 20


def volts(omega):
    """dsPIC voltage of a wheel speed [rad/s]: 3.2 V per kHz of tooth frequency, 60 teeth."""
    return np.asarray(omega, dtype=float) * TEETH / (2.0 * np.pi) / F_FULL * V_FULL


def table_input(values):
    def f(t):
        return float(values[min(int(round(t / TS)), len(values) - 1)])
    return f


@pytest.fixture(scope="module")
def fmu():
    f = FMU(FMU_PATH)
    yield f
    f.cleanup()


# ------------------------------------------------------------------ signal chain
def test_slip_and_acceleration_match_equations_5_18_1():
    """Wheel decelerating and recovering at a constant 10 m/s vehicle speed, brakes off
    (p = 0: ABS never armed).  Same formulas in double precision: 1e-12 of the values."""
    n = 600
    t = np.arange(n) * TS
    v_wheel = 10.0 - 40.0 * np.clip(t - 0.1, 0, 0.1) + 30.0 * np.clip(t - 0.3, 0, 0.1)
    omega = v_wheel / R
    res = simulate_single(FMU_PATH, inputs={"ws_voltage_l": table_input(volts(omega)), "vbox_speed": 10.0},
                          stop=n * TS, step=TS)
    yf, _ = lfilter([BETA], [1.0, -(1.0 - BETA)], omega, zi=[(1.0 - BETA) * omega[0]])
    k = np.arange(n)
    back = np.minimum(k, N_WIN)
    acc = np.zeros(n)
    acc[1:] = (yf[1:] - yf[k[1:] - back[1:]]) / (back[1:] * TS) * R
    slip = (10.0 - yf * R) / 10.0
    np.testing.assert_allclose(res["slip_estimate_l"][1:], slip, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["wheel_accel_l"][1:], acc, rtol=0, atol=1e-9)  # 1e-16 * 30 rad/s / 20 ms
    assert np.all(res["v_reference"][1:] == 10.0)
    assert np.all(res["phase_l"] == 0) and np.all(res["inlet_voltage_l"] == 0.0)


# ------------------------------------------------------------------ closed loop vs python-control
def run_loop(fmu, params, omega0, p0, plant_d, n):
    """The FMU with an ideal actuator (caliper pressure = the last pressure target) on the
    discrete plant x+ = A x + B dp (states d_omega, d_Fx around omega_eq, p_eq)."""
    inst = fmu.instantiate("loop")
    try:
        inst.initialize(params, 0.0, n * TS + 1.0)
        a, b = np.asarray(plant_d.A), np.asarray(plant_d.B)[:, 0]
        x = np.array([omega0["d_omega"], omega0["d_fx"]])
        pm = p0["p_eq"]
        out = {"p": np.empty(n), "omega": np.empty(n), "integral": np.empty(n), "phase": np.empty(n, int)}
        for k in range(n):
            inst.set("ws_voltage_l", float(volts(omega0["omega_eq"] + x[0])))
            inst.set("vbox_speed", p0["v"])
            inst.set("p_measured_l", pm)
            out["omega"][k] = omega0["omega_eq"] + x[0]
            inst.step(k * TS, TS)
            p = inst.get("pressure_target_l")
            out["p"][k], out["integral"][k], out["phase"][k] = p, inst.get("integral_l"), inst.get("phase_l")
            x = a @ x + b * (pm - p0["p_eq"])  # the pressure held over [t_k, t_k+1) is the last target
            pm = p
        kp = inst.get("proportional_gain")
        return out, kp
    finally:
        inst.free()


def test_pi_loop_on_linearised_wheel_and_tyre_matches_python_control(fmu):
    """Linearised wheel + tyre at v = 8.33 m/s, slip 0.12 (below the peak), Fz = 4.5 kN:
        J d(dw)/dt = R dFx - k_T dp,  (sigma/v) d(dFx)/dt = C_s d(slip) - dFx,  d(slip) = -R dw / v
    with C_s = Fz dmu/dslip of the dry-asphalt Burckhardt curve and the tyre's relaxation length
    0.1 m.  The reference closes the loop in python-control from the FMU's documented discrete
    blocks (equation-5 filter, slip, PI, one sample of delay) at the FMU's default gains.  With
    the ideal actuator the pressure moves by far less per sample than the servo's full-rate
    reach, so the back-calculation (toward that reach) never acts: the reference is the plain
    PI.  Only the rounding differs: 1e-9 of the signal ranges."""
    v, slip0, fz, relax = 25.0 / 3.0, 0.12, 4500.0, 0.1
    c1, c2, c3 = 1.2801, 23.99, 0.52
    c_s = fz * (c1 * c2 * np.exp(-c2 * slip0) - c3)
    wc = fmu.variables["crossover_frequency"].start
    ti = fmu.variables["integral_time"].start
    reach = fmu.variables["pressure_servo_time"].start * min(fmu.variables["build_rate_full"].start,
                                                             fmu.variables["dump_rate_full"].start)
    kp = wc * J * v / (R * KT)
    plant = control.ss([[0.0, R / J], [-c_s * R / relax, -v / relax]], [[-KT / J], [0.0]], [[1.0, 0.0]], [[0.0]],
                       inputs=["u"], outputs=["y"], states=["dw", "dfx"])
    plant_d = control.c2d(plant, TS, method="zoh")
    # controller: states z1 = yf(k-1), z2 = I(k), z3 = p(k-1) (the actuator's one-sample delay)
    g = R / v  # d e / d yf
    a_k = np.array([[(1 - BETA), 0, 0],
                    [TS * kp / ti * g * (1 - BETA), 1, 0],
                    [kp * g * (1 - BETA), 1, 0]])
    b_k = np.array([[BETA], [TS * kp / ti * g * BETA], [kp * g * BETA]])
    ctrl = control.ss(a_k, b_k, [[0, 0, 1], [kp * g * (1 - BETA), 1, 0]], [[0], [kp * g * BETA]], TS,
                      inputs=["y"], outputs=["u", "p"], states=["yf", "I", "pm"])
    loop = control.interconnect([plant_d, ctrl], inplist=[], outlist=["y", "p"], check_unused=False)
    omega_eq = v * (1.0 - slip0) / R
    p_eq = 60e5
    omega_start = v * (1.0 - 0.16) / R          # slip 0.16 > target 0.12: regulation from sample 0
    dw0 = omega_start - omega_eq
    dfx0 = c_s * (-R * dw0 / v)                  # tyre force settled at the initial slip
    e0 = g * dw0                                 # d e of the first sample (yf0 = y0)
    x0 = [dw0, dfx0, dw0, -kp * e0, 0.0]         # bumpless: p(0) = measured p_eq
    n = 1500
    ref = control.initial_response(loop, T=np.arange(n) * TS, X0=x0)
    y_ref, p_ref = ref.outputs[0], ref.outputs[1] + p_eq

    out, kp_fmu = run_loop(fmu, {"slip_target": slip0}, {"d_omega": dw0, "d_fx": dfx0, "omega_eq": omega_eq},
                           {"p_eq": p_eq, "v": v}, plant_d, n)
    assert kp_fmu == pytest.approx(kp, rel=1e-12)
    assert np.all(out["phase"] >= 2)            # regulating throughout
    assert np.max(np.abs(np.diff(out["p"]))) < 0.1 * reach   # linear: the servo never saturates
    np.testing.assert_allclose(out["omega"] - omega_eq, y_ref, rtol=0, atol=1e-9 * abs(dw0))
    np.testing.assert_allclose(out["p"], p_ref, rtol=0, atol=1e-9 * np.ptp(p_ref))
    # stable; the PI zero near the wheel-tyre lag at this slip (J v / (R^2 C_s) = 31 ms against
    # T_i = 50 ms) leaves no slow pole: the slowest is -6.0 1/s (it was -0.8 1/s with the
    # integrator design T_i = 4 / w_c = 0.33 s), so 1.5 s end within 2 % of the initial error
    poles = np.log(np.linalg.eigvals(np.asarray(loop.A)).astype(complex)) / TS
    assert np.max(poles.real) < -5.0
    assert abs(out["omega"][-1] - omega_eq) < 0.02 * abs(dw0)


# ------------------------------------------------------------------ anti-windup
def test_back_calculation_bounds_the_integral_while_the_pressure_cannot_follow(fmu):
    """Regulation starts at slip 0.3 with 50 bar measured; then the slip drops to 0.10 (below
    the 0.17 target: more pressure wanted) while the measured pressure stays at 50 bar, as when
    the pedal circuit limits it.  Without filter (beta = 1) the error e is exactly constant.
    The servo can realise at most hi = p_m + T_servo x build_rate_full (17.9 bar above p_m at
    the defaults), so the discrete law, solved by hand here, is a ramp
        I+ = I + Ts K_p e / T_i                               while K_p e + I <= hi,
    then the back-calculation  I+ = I + Ts (K_p e / T_i + (hi - K_p e - I) / T_t)  with the
    fixed point I* = hi - K_p e + K_p e T_t / T_i, reached geometrically with ratio 1 - Ts / T_t
    (rounding only: 1e-9 of the pressures).  Without the tracking term the integral would grow
    by K_p e / T_i every second without bound; with it the target stays within K_p e T_t / T_i
    of the servo's reach."""
    v, pm, n = 25.0 / 3.0, 50e5, 2000
    ti, tt, target = 0.05, 0.025, 0.17
    slips = np.full(n, 0.10)
    slips[0] = 0.3
    omega = v * (1.0 - slips) / R
    res = simulate_single(FMU_PATH, {"filter_beta": 1.0, "integral_time": ti, "tracking_time": tt,
                                     "slip_target": target},
                          inputs={"ws_voltage_l": table_input(volts(omega)), "vbox_speed": v, "p_measured_l": pm},
                          stop=n * TS, step=TS)
    hi = pm + fmu.variables["pressure_servo_time"].start * fmu.variables["build_rate_full"].start
    kp = 12.0 * J * v / (R * KT)
    e0, e = target - 0.3, target - 0.10
    i0 = pm - kp * e0                                   # bumpless start: first target = p_m
    i1 = i0 + TS * kp * e0 / ti                         # sample 0: target p_m, inside the reach
    k = np.arange(1, n)
    ramp = i1 + (k - 1) * TS * kp * e / ti              # I_k while K_p e + I_(k-1) <= hi
    k_sat = int(np.flatnonzero(kp * e + ramp > hi)[0])  # the first sample whose target exceeds hi
    i_star = hi - kp * e + kp * e * tt / ti
    expected = ramp.copy()
    expected[k_sat + 1:] = i_star + (ramp[k_sat] - i_star) * (1.0 - TS / tt) ** (k[k_sat + 1:] - k[k_sat])
    assert 100 < k_sat < 500                            # the ramp and the tracking both show
    # row k holds I_k, the integral after sample k - 1; the target of sample k (row k + 1) is
    # K_p e_k + I_k, the integral before that sample's update
    np.testing.assert_allclose(res["integral_l"][1:n], expected, rtol=0, atol=1e-9 * pm)
    assert abs(res["integral_l"][-1] - i_star) < 1e-9 * pm
    np.testing.assert_allclose(res["pressure_target_l"][2:], kp * e + expected, rtol=0, atol=1e-9 * pm)
    assert res["pressure_target_l"][-1] == pytest.approx(hi + kp * e * tt / ti, rel=1e-9)


# ------------------------------------------------------------------ modes, Table 4, activation
def test_activation_modes_and_table4_voltages():
    """Speed 8.33 m/s, pressure rises through p_min = 0.7 bar at 0.05 s (armed: mode 1, valves in
    the pump state), the slip passes the 0.17 target at 0.1 s and swings about it (regulating:
    modes 2-4 with Table 4 voltages, outlet/inlet: hold 0/12, dump 12/12, build 0/0; pump relay
    on while armed), and the speed falls below v_min = 2.5 m/s at 0.4 s (ABS ends: mode 0, pump
    state)."""
    n = 500
    t = np.arange(n) * TS
    v = np.where(t < 0.4, 25.0 / 3.0, 2.0)
    slip = np.where(t < 0.1, 0.05, 0.171 + 0.1 * np.sin(2 * np.pi * 8 * (t - 0.1)))
    p = np.where(t < 0.05, 0.0, 40e5 + 20e5 * np.sin(2 * np.pi * 5 * t))
    omega = v * (1.0 - slip) / R
    res = simulate_single(FMU_PATH, {"slip_target": 0.17},
                          inputs={"ws_voltage_l": table_input(volts(omega)), "vbox_speed": table_input(v),
                                  "p_measured_l": table_input(p)}, stop=n * TS, step=TS)
    ph = res["phase_l"][1:]
    slip_fmu = res["slip_estimate_l"][1:]
    armed = np.flatnonzero(ph > 0)[0]
    assert armed == round(0.05 / TS)
    regulating = np.flatnonzero(ph >= 2)[0]
    assert regulating == np.flatnonzero(slip_fmu > 0.17)[0]
    assert np.all(ph[armed:regulating] == 1)
    assert np.all(ph[round(0.4 / TS):] == 0) and np.all(ph[regulating:round(0.4 / TS)] >= 2)
    assert set(ph[regulating:round(0.4 / TS)]) == {2, 3, 4}
    voltages = {0: (0.0, 0.0), 1: (0.0, 0.0), 2: (0.0, 12.0), 3: (12.0, 12.0), 4: (0.0, 0.0)}
    for mode, (outlet, inlet) in voltages.items():
        sel = ph == mode
        assert np.all(res["outlet_voltage_l"][1:][sel] == outlet) and np.all(res["inlet_voltage_l"][1:][sel] == inlet)
    assert np.all(res["pump_relay"][1:] == np.where(ph > 0, 12.0, 0.0))
    changes = np.sum(np.diff(res["inlet_voltage_l"]) != 0) + np.sum(np.diff(res["outlet_voltage_l"]) != 0)
    assert res["valve_switch_count_l"][-1] == changes
    # the right wheel saw no pressure: never armed
    assert np.all(res["phase_r"] == 0)


@pytest.mark.parametrize("params, fragment", [
    ({"fit_slip_low": 0.2, "fit_slip_mid": 0.1}, "fit_slip_low/mid/high"),
    ({"min_pulse_time": 0.03}, "min_pulse_time = 0.03"),
    ({"slip_target_min": 0.3, "slip_target_max": 0.2}, "slip_target_min = 0.3"),
    ({"filter_beta": 0.0}, "filter_beta = 0"),
    ({"decel_initial": 20.0}, "decel_initial = 20 m/s2: must be in [0, decel_max = 9.80665 m/s2]"),
    ({"integral_time": -1.0}, "integral_time"),
])
def test_bad_parameters_are_refused_with_a_message(fmu, params, fragment):
    inst = fmu.instantiate("bad")
    try:
        with pytest.raises(FMUError) as err:
            inst.initialize(params)
        assert any(fragment in line for line in err.value.log), err.value.log
    finally:
        inst.free()
