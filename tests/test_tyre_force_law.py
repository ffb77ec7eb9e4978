"""The tyre's force law (models_src/tyre/force_law.c) compiled alone and called through ctypes.

References, all independent of the C source: the Pac2002 Magic Formula and Burckhardt's eq. (3)
written again in numpy from the formulas (Pacejka, Tyre and Vehicle Dynamics, 2002, ch. 4:
pure slip without shifts, combined slip by the cosine weighting functions; models_src/SOURCES.md
"Tyre" for Burckhardt and its coefficient table), the analytic peak slip s* = ln(C1 C2/C3)/C2,
and the models_src/SOURCES.md figure for the UAZ set (peak mu near 1.15 at slip 0.165 at 5 kN).
The parameters are the FMU's defaults, read from modelDescription.xml.
"""
from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from conftest import tyre_unit
from master.paths import fmu_dir
from master.execution.fmi import FMU

FMU_DIR = fmu_dir()

FIELDS = ["pcx1", "pdx1", "pdx2", "pex1", "pex2", "pex3", "pkx1", "pkx2", "pkx3",
          "pcy1", "pdy1", "pdy2", "pey1", "pey2", "pky1", "pky2",
          "rbx1", "rbx2", "rcx1", "rby1", "rby2", "rcy1", "qbz1", "qcz1", "qdz1"]


class ForceLawParams(ctypes.Structure):
    """Mirror of ForceLawParams in force_law.h (checked against force_law_params_size())."""
    _fields_ = ([("law", ctypes.c_int), ("fz_nominal", ctypes.c_double), ("unloaded_radius", ctypes.c_double)]
                + [(f, ctypes.c_double) for f in FIELDS]
                + [(f, ctypes.c_double) for f in ("c1", "c2", "c3", "c4", "load_sensitivity")])


class ForceLawOutput(ctypes.Structure):
    _fields_ = [(f, ctypes.c_double) for f in ("fx", "fy", "mz", "slip_slope", "slip_stiffness")]


# models_src/SOURCES.md "Tyre" table (Kiencke & Nielsen), typed in here independently of the C source
BURCKHARDT = {1: (1.2801, 23.99, 0.52), 2: (0.857, 33.822, 0.347), 3: (1.1973, 25.168, 0.5373),
              4: (1.3713, 6.4565, 0.6691), 5: (0.4004, 33.708, 0.1204), 6: (0.1946, 94.129, 0.0646),
              7: (0.05, 306.39, 0.0)}


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    """force_law.c alone as a shared library, its symbols exported."""
    lib = ctypes.CDLL(str(tyre_unit(tmp_path_factory, "force_law.c")))
    d, pd = ctypes.c_double, ctypes.POINTER(ctypes.c_double)
    lib.force_law.argtypes = [ctypes.POINTER(ForceLawParams), d, d, d, d, d, ctypes.POINTER(ForceLawOutput)]
    lib.force_law.restype = None
    lib.force_law_slip_stiffness.argtypes = [ctypes.POINTER(ForceLawParams), d, d]
    lib.force_law_slip_stiffness.restype = d
    lib.force_law_burckhardt_surface.argtypes = [ctypes.c_int, pd, pd, pd]
    lib.force_law_burckhardt_surface.restype = ctypes.c_int
    lib.force_law_params_size.restype = ctypes.c_size_t
    return lib


@pytest.fixture(scope="module")
def p():
    """Parameter start values from the model description."""
    f = FMU(FMU_DIR / "tyre.fmu")
    out = {n: float(v.start) for n, v in f.variables.items()
           if v.causality == "parameter" and v.type in ("Real", "Integer")}
    f.cleanup()
    return out


def params(p, law=0, surface=None):
    s = ForceLawParams(law=law, fz_nominal=p["fz_nominal"], unloaded_radius=p["unloaded_radius"],
                       **{f: p[f] for f in FIELDS})
    c1, c2, c3 = BURCKHARDT[surface] if surface else (p["burckhardt_c1"], p["burckhardt_c2"], p["burckhardt_c3"])
    s.c1, s.c2, s.c3, s.c4, s.load_sensitivity = c1, c2, c3, p["burckhardt_c4"], p["friction_load_sensitivity"]
    return s


def call(lib, prm, fz, slip, tan_alpha=0.0, speed=10.0, mu_scale=1.0, slope=False):
    out = ForceLawOutput()
    lib.force_law(ctypes.byref(prm), fz, slip, tan_alpha, speed, mu_scale, ctypes.byref(out))
    return (out.fx, out.fy, out.mz) + ((out.slip_slope,) if slope else ())


def call_many(lib, prm, fz, slip, tan_alpha, speed, mu_scale):
    return np.array([call(lib, prm, *args) for args in zip(fz, slip, tan_alpha, speed, mu_scale)]).T


# ---------------------------------------------------------------- independent references (numpy)

def mf_reference(p, fz, slip, tan_alpha=0.0, mu_scale=1.0):
    """Pac2002 pure slip without shifts (S_H = S_V = 0, PEX4 = 0), combined by G_xa, G_yk.

    Inputs in the FMU's convention: slip + braking (kappa = -slip), tan_alpha + when the contact
    slides left (ISO), so F_y opposes it.  Returns fx, fy, mz (mz = -trail * fy)."""
    fz, kappa, a = np.asarray(fz, float), -np.asarray(slip, float), np.asarray(tan_alpha, float)
    fz0 = p["fz_nominal"]
    dfz = (fz - fz0) / fz0
    # longitudinal (book eqs. 4.E9-4.E18)
    d_x = np.maximum((p["pdx1"] + p["pdx2"] * dfz) * mu_scale, 0.0) * fz
    e_x = np.minimum(p["pex1"] + p["pex2"] * dfz + p["pex3"] * dfz ** 2, 1.0)
    k_x = fz * (p["pkx1"] + p["pkx2"] * dfz) * np.exp(p["pkx3"] * dfz)
    b_x = k_x / (p["pcx1"] * d_x)
    bk = b_x * kappa
    fx0 = d_x * np.sin(p["pcx1"] * np.arctan(bk - e_x * (bk - np.arctan(bk))))
    # lateral (4.E19-4.E30), cornering stiffness by PKY1, PKY2
    d_y = np.maximum((p["pdy1"] + p["pdy2"] * dfz) * mu_scale, 0.0) * fz
    e_y = np.minimum(p["pey1"] + p["pey2"] * dfz, 1.0)
    k_y = p["pky1"] * fz0 * np.sin(2.0 * np.arctan(fz / (p["pky2"] * fz0)))
    b_y = k_y / (p["pcy1"] * d_y)
    ba = b_y * a
    fy0 = -d_y * np.sin(p["pcy1"] * np.arctan(ba - e_y * (ba - np.arctan(ba))))
    # combined slip (4.E50-4.E67 without shifts)
    g_xa = np.cos(p["rcx1"] * np.arctan(p["rbx1"] * np.cos(np.arctan(p["rbx2"] * kappa)) * a))
    g_yk = np.cos(p["rcy1"] * np.arctan(p["rby1"] * np.cos(np.arctan(p["rby2"] * a)) * kappa))
    fx, fy = g_xa * fx0, g_yk * fy0
    trail = p["qdz1"] * p["unloaded_radius"] * fz / fz0 * np.cos(p["qcz1"] * np.arctan(p["qbz1"] * a))  # alpha* = tan
    return fx, fy, -trail * fy


def burckhardt_reference(p, surface, fz, slip, tan_alpha=0.0, speed=10.0, mu_scale=1.0):
    """Eq. (3) on the resultant slip s (clipped at 1), friction falling with load (1.1.3), the
    force opposing the sliding direction."""
    c1, c2, c3 = BURCKHARDT[surface]
    s = np.hypot(slip, tan_alpha)
    se = np.minimum(s, 1.0)
    mu = (c1 * (1 - np.exp(-c2 * se)) - c3 * se) * np.exp(-p["burckhardt_c4"] * se * speed)
    mu = np.maximum(mu * mu_scale * np.maximum(1.0 - p["friction_load_sensitivity"] * (fz - p["fz_nominal"])
                                               / p["fz_nominal"], 0.1), 0.0)
    fx, fy = -mu * fz * slip / s, -mu * fz * tan_alpha / s
    trail = p["qdz1"] * p["unloaded_radius"] * fz / p["fz_nominal"] * np.cos(
        p["qcz1"] * np.arctan(p["qbz1"] * tan_alpha))
    return fx, fy, -trail * fy


# ---------------------------------------------------------------- tests

def test_struct_layout_matches_the_header(lib):
    assert ctypes.sizeof(ForceLawParams) == lib.force_law_params_size()


def test_magic_formula_matches_numpy_reference_on_random_inputs(lib, p):
    """2000 random (load, slip, slip angle, friction) points: the C force law equals the numpy
    Pac2002 within 1e-9 relative (both evaluate the same closed form in double precision; any
    difference in a term or a sign is many orders larger)."""
    rng = np.random.default_rng(1)
    n = 2000
    fz = rng.uniform(300.0, 15000.0, n)
    slip = rng.uniform(-1.5, 1.5, n)
    tan_a = np.tan(np.radians(rng.uniform(-30.0, 30.0, n))) * (rng.random(n) < 0.7)
    mu = rng.uniform(0.1, 1.5, n)
    got = call_many(lib, params(p), fz, slip, tan_a, np.full(n, 8.0), mu)
    ref = np.array(mf_reference(p, fz, slip, tan_a, mu))
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * fz.max())


@pytest.mark.parametrize("surface", sorted(BURCKHARDT))
def test_burckhardt_matches_eq3_on_random_inputs(lib, p, surface):
    """Eq. (3) with the notes' coefficients, the Gillespie load dependency and the speed term."""
    c = [ctypes.c_double() for _ in range(3)]
    assert lib.force_law_burckhardt_surface(surface, *[ctypes.byref(x) for x in c]) == 0
    assert tuple(x.value for x in c) == BURCKHARDT[surface]
    rng = np.random.default_rng(surface)
    n = 500
    fz = rng.uniform(300.0, 15000.0, n)
    slip = rng.uniform(-1.3, 1.3, n)
    tan_a = rng.uniform(-0.5, 0.5, n) * (rng.random(n) < 0.5)
    speed = rng.uniform(0.0, 30.0, n)
    mu = rng.uniform(0.1, 1.5, n)
    got = call_many(lib, params(p, law=1, surface=surface), fz, slip, tan_a, speed, mu)
    ref = np.array(burckhardt_reference(p, surface, fz, slip, tan_a, speed, mu))
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * fz.max())
    assert lib.force_law_burckhardt_surface(8, *[ctypes.byref(x) for x in c]) == -1


@pytest.mark.parametrize("surface", [1, 2, 3, 4, 5, 6])
def test_burckhardt_peak_at_analytic_slip(lib, p, surface):
    """With C4 = 0 the peak of eq. (3) lies at s* = ln(C1 C2 / C3) / C2 (models_src/SOURCES.md);
    found on a 1e-5 grid, so within 2e-5."""
    prm = params(p, law=1, surface=surface)
    prm.c4 = 0.0
    c1, c2, c3 = BURCKHARDT[surface]
    s_star = math.log(c1 * c2 / c3) / c2
    slips = np.arange(1e-4, 1.0, 1e-5)
    fx = np.array([call(lib, prm, 5000.0, s)[0] for s in slips])
    assert slips[np.argmin(fx)] == pytest.approx(s_star, abs=2e-5)


def test_uaz_peak_matches_the_published_figure(lib, p):
    """models_src/SOURCES.md: the UAZ set 'gives a peak mu near 1.15 at slip 0.165 at 5 kN' (the notes
    give two and three digits: +-0.01 and +-0.005)."""
    prm = params(p)
    slips = np.linspace(0.01, 0.6, 5901)
    fx = np.array([call(lib, prm, 5000.0, s)[0] for s in slips])
    assert -fx.min() / 5000.0 == pytest.approx(1.15, abs=0.01)
    assert slips[np.argmin(fx)] == pytest.approx(0.165, abs=0.005)
    # locked wheel: the sliding friction the report's locked-wheel figures rest on
    assert -call(lib, prm, 5000.0, 1.0)[0] / 5000.0 == pytest.approx(0.74, abs=0.01)


@pytest.mark.parametrize("law,surface", [(0, None), (1, 1), (1, 6)])
def test_slip_stiffness_is_the_slope_at_zero_slip(lib, p, law, surface):
    """force_law_slip_stiffness = -dFx/dslip at zero slip (central difference of the law itself at
    +-1e-7; 1e-5 relative covers the truncation error of the difference)."""
    prm = params(p, law=law, surface=surface)
    for fz in (1000.0, 4000.0, 9000.0):
        h = 1e-7
        slope = -(call(lib, prm, fz, h)[0] - call(lib, prm, fz, -h)[0]) / (2 * h)
        assert lib.force_law_slip_stiffness(ctypes.byref(prm), fz, 1.0) == pytest.approx(slope, rel=1e-5)
        # force_law reports the same number for its load and friction, at any slip (the FMU takes it from there)
        for slip, tan_a, mu in ((0.0, 0.0, 1.0), (0.12, 0.03, 0.7), (-0.4, -0.1, 1.2)):
            out = ForceLawOutput()
            lib.force_law(ctypes.byref(prm), fz, slip, tan_a, 10.0, mu, ctypes.byref(out))
            assert out.slip_stiffness == lib.force_law_slip_stiffness(ctypes.byref(prm), fz, mu)


@pytest.mark.parametrize("law,surface", [(0, None), (1, 1), (1, 4)])
def test_local_slip_slope_is_the_derivative_of_the_reference(lib, p, law, surface):
    """slip_slope = -dfx/dslip of the independent numpy law (central difference, step 1e-6:
    truncation ~1e-10 relative), with and without a slip angle, before and beyond the peak:
    the nonlinear relaxation length of the tread rests on it.  Burckhardt's kink at the
    resultant slip 1 (where eq. 3 is clipped) is left out."""
    rng = np.random.default_rng(7 + law)
    prm = params(p, law=law, surface=surface)
    h = 1e-6
    for _ in range(400):
        fz, slip, speed, mu = rng.uniform(500, 12000), rng.uniform(-1.2, 1.2), rng.uniform(0, 25), rng.uniform(0.3, 1.3)
        tan_a = rng.uniform(-0.3, 0.3) if rng.random() < 0.5 else 0.0
        if law == 1:
            if abs(np.hypot(slip, tan_a) - 1.0) < 1e-3 or np.hypot(slip, tan_a) < 1e-3:
                continue
            f = lambda s: burckhardt_reference(p, surface, fz, s, tan_a, speed, mu)[0]  # noqa: E731
        else:
            f = lambda s: mf_reference(p, fz, s, tan_a, mu)[0]  # noqa: E731
        ref = -(f(slip + h) - f(slip - h)) / (2 * h)
        got = call(lib, prm, fz, slip, tan_a, speed, mu, slope=True)[3]
        assert got == pytest.approx(ref, rel=1e-5, abs=1e-6 * fz), (fz, slip, tan_a)
    # at zero slip it is the slip stiffness
    assert call(lib, prm, 4000.0, 0.0, 0.0, 10.0, 1.0, slope=True)[3] == pytest.approx(
        lib.force_law_slip_stiffness(ctypes.byref(prm), 4000.0, 1.0), rel=1e-12)


def test_no_load_no_force(lib, p):
    for law in (0, 1):
        assert call(lib, params(p, law=law, surface=1), 0.0, 0.3, 0.1) == (0.0, 0.0, 0.0)
        assert call(lib, params(p, law=law, surface=1), -50.0, 0.3, 0.1) == (0.0, 0.0, 0.0)
