"""The tyre's road (models_src/tyre/road.c) compiled alone and called through ctypes.

References: numpy's linear interpolation for the profile lookup, and a brute-force evaluation
of the cam enveloping, h(xc) = max over |u| <= ae of z(xc + u) - E(u) on a dense grid of u
(plus every profile node, where a maximum on a convex corner lies), on random profiles of
several kinds; malformed files against the format the FMU documents.
"""
from __future__ import annotations

import ctypes

import numpy as np
import pytest

from conftest import tyre_unit

D, PD = ctypes.c_double, ctypes.POINTER(ctypes.c_double)


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    """road.c alone as a shared library, its symbols exported."""
    lib = ctypes.CDLL(str(tyre_unit(tmp_path_factory, "road.c")))
    lib.road_load.argtypes = [ctypes.c_char_p, ctypes.POINTER(ctypes.c_void_p), ctypes.c_char_p, ctypes.c_size_t]
    lib.road_load.restype = ctypes.c_int
    lib.road_free.argtypes = [ctypes.c_void_p]
    lib.road_points.argtypes = [ctypes.c_void_p]
    lib.road_points.restype = ctypes.c_size_t
    lib.road_point.argtypes = [ctypes.c_void_p, D, PD, PD, PD]
    lib.road_set_cam.argtypes = [ctypes.c_void_p, D, D, D]
    lib.road_cam_height.argtypes = [ctypes.c_void_p, D, PD, PD]
    lib.road_cam_height_grid.argtypes = [ctypes.c_void_p, D, PD, PD]
    lib.road_point_near.argtypes = [ctypes.c_void_p, D, PD, PD, PD]
    return lib


class Road:
    def __init__(self, lib, path):
        self.lib, self.ptr = lib, ctypes.c_void_p()
        msg = ctypes.create_string_buffer(512)
        self.status = lib.road_load(str(path).encode(), ctypes.byref(self.ptr), msg, len(msg))
        self.msg = msg.value.decode()

    def point(self, x):
        z, s, mu = D(), D(), D()
        self.lib.road_point(self.ptr, x, ctypes.byref(z), ctypes.byref(s), ctypes.byref(mu))
        return z.value, s.value, mu.value

    def cam(self, xc):
        h, dh = D(), D()
        self.lib.road_cam_height(self.ptr, xc, ctypes.byref(h), ctypes.byref(dh))
        return h.value, dh.value

    def cam_grid(self, xc):
        h, dh = D(), D()
        self.lib.road_cam_height_grid(self.ptr, xc, ctypes.byref(h), ctypes.byref(dh))
        return h.value, dh.value

    def point_near(self, x):
        z, s, mu = D(), D(), D()
        self.lib.road_point_near(self.ptr, x, ctypes.byref(z), ctypes.byref(s), ctypes.byref(mu))
        return z.value, s.value, mu.value

    def free(self):
        self.lib.road_free(self.ptr)


def write(path, x, z, mu=None):
    cols = [x, z] if mu is None else [x, z, mu]
    np.savetxt(path, np.column_stack(cols), delimiter=",", fmt="%.17g", header="x z [mu]")
    return path


def cam_shape(u, ae, be, ce):
    t = np.minimum(np.abs(u) / ae, 1.0)
    return be * (1.0 - (1.0 - t ** ce) ** (1.0 / ce))


def cam_slope(u, ae, be, ce):
    t = np.abs(u) / ae
    return np.sign(u) * be / ae * t ** (ce - 1) * (1 - t ** ce) ** (1 / ce - 1)


def brute_force(x, z, xc, ae, be, ce, n=40001):
    """max over u of z(xc+u) - E(u) with z held flat beyond the ends; dh/dxc from where it rests:
    the segment slope if the maximum lies inside a segment, the cam slope E'(u) if on a node."""
    u = np.linspace(-ae, ae, n)
    nodes = x[(x > xc - ae) & (x < xc + ae)] - xc
    u = np.concatenate([u, nodes])
    g = np.interp(xc + u, x, z) - cam_shape(u, ae, be, ce)
    k = np.argmax(g)
    uk = u[k]
    if k >= n:                                        # a node
        dh = cam_slope(uk, ae, be, ce)
    else:
        xs = xc + uk
        i = np.searchsorted(x, xs) - 1
        dh = 0.0 if i < 0 or i >= len(x) - 1 else (z[i + 1] - z[i]) / (x[i + 1] - x[i])
    return g[k], dh


def profiles(rng):
    """(name, x, z): a class-B-like random road, a rough sett-like road with steps and gaps, a
    ramp, and sparse random points: every case the enveloping has (tangent, corner, window end)."""
    x = np.arange(0.0, 6.0, 0.02)
    yield "smooth", x, 0.004 * np.cumsum(rng.normal(size=x.size)) * 0.2
    x = np.sort(rng.uniform(0.0, 6.0, 400))
    z = np.repeat(rng.normal(0.0, 0.01, 40), 10) + rng.normal(0.0, 0.001, 400)
    z[rng.random(400) < 0.05] -= 0.02
    yield "setts", x, z
    yield "ramp", np.array([0.0, 2.0, 2.5, 3.2, 3.7, 6.0]), np.array([0.0, 0.0, 0.1, 0.1, 0.0, 0.0])
    yield "sparse", np.sort(rng.uniform(0.0, 6.0, 25)), rng.normal(0.0, 0.05, 25)


@pytest.mark.parametrize("ce", [2.0, 1.8, 3.0])
def test_cam_height_matches_brute_force(lib, tmp_path, ce):
    """At 100 random cam positions per profile (including positions whose window passes the
    profile ends), the exact per-piece search equals the brute-force maximum within 1e-8 m (the
    grid's error is below 1e-9 m: on a segment the maximum is a smooth tangency where the error
    is E'' du^2/8 ~ 1e-10 m, on a corner it is a node, which the grid contains), and dh within
    1e-6 (where two candidates tie, either slope is right: those points are skipped)."""
    rng = np.random.default_rng(int(ce * 10))
    r0 = 0.403
    ae, be = 1.0 * r0, 1.0 * r0
    for name, x, z in profiles(rng):
        road = Road(lib, write(tmp_path / f"{name}.csv", x, z))
        assert road.status == 0, road.msg
        lib.road_set_cam(road.ptr, ae, be, ce)
        try:
            for xc in rng.uniform(x[0] - 0.6, x[-1] + 0.6, 100):
                h, dh = road.cam(xc)
                h_ref, dh_ref = brute_force(x, z, xc, ae, be, ce)
                assert h == pytest.approx(h_ref, abs=1e-8), (name, xc)
                # a tie between two resting points (a kink of h) makes dh one-sided: skip it
                h_lo, _ = brute_force(x, z, xc - 1e-5, ae, be, ce)
                h_hi, _ = brute_force(x, z, xc + 1e-5, ae, be, ce)
                smooth = abs((h_hi - h_ref) - (h_ref - h_lo)) < 1e-9
                if smooth:
                    assert dh == pytest.approx(dh_ref, abs=1e-6), (name, xc)
        finally:
            road.free()


def test_cam_follows_a_constant_slope_exactly(lib, tmp_path):
    """The default cam (a circle of the tyre radius) on a straight 1:5 slope rests tangent to it:
    its centre lies R0/cos(beta) above the line, so its lowest point R0 (1/cos(beta) - 1) above
    the line under the centre (geometry)."""
    r0 = 0.403
    x = np.array([0.0, 10.0])
    z = 0.2 * x
    road = Road(lib, write(tmp_path / "slope.csv", x, z))
    lib.road_set_cam(road.ptr, r0, r0, 2.0)
    beta = np.arctan(0.2)
    for xc in (2.0, 5.0, 7.5):
        h, dh = road.cam(xc)
        assert h == pytest.approx(0.2 * xc + r0 * (1 / np.cos(beta) - 1), abs=1e-12)
        assert dh == pytest.approx(0.2, abs=1e-12)
    road.free()


@pytest.mark.parametrize("spec", [
    {"kind": "iso8608", "class": "B", "length": 60.0, "seed": 1},
    {"kind": "belgian", "length": 40.0, "seed": 2},
    {"kind": "belgian", "model": "setts", "length": 40.0, "seed": 3},
    {"kind": "ramps", "count": 2, "length": 30.0},
], ids=["class_B", "belgian_iso", "belgian_setts", "ramps"])
def test_cam_grid_equals_the_full_search(lib, tmp_path, spec):
    """The FMU's cam query (road_cam_height_grid: the full search only at grid points, between them
    the candidates between the two resting points found there) against the full search
    (road_cam_height, itself checked against brute force above): bit-identical h and dh, since it
    takes the maximum of the same candidates computed alike; on the terrains the scenarios drive
    (master.system.terrain) and three cam shapes, at random points (including windows past the
    ends) and along a rolling sweep of 0.7 mm steps forward and back (the grid filled as a wheel
    fills it).  Either exact slope is right only at an exact tie of two resting points, which
    these roads do not have: any difference fails."""
    from master.system.terrain import write_track
    path = write_track(spec, tmp_path / "road.csv")
    length = spec["length"]
    rng = np.random.default_rng(11)
    sweep = np.arange(0.0, 6.0, 0.0007) + length / 3
    for ce, ae in ((2.0, 0.403), (3.0, 0.3), (1.5, 0.5)):
        road = Road(lib, path)
        assert road.status == 0, road.msg
        lib.road_set_cam(road.ptr, ae, 0.403, ce)
        try:
            for xc in np.concatenate([sweep, sweep[::-1], rng.uniform(-1.0, length + 1.0, 3000)]):
                assert road.cam_grid(xc) == road.cam(xc), (ce, ae, xc)
        finally:
            road.free()


def test_point_near_equals_point(lib, tmp_path):
    """road_point_near (the FMU's lookup, starting at the segment of its last call) returns exactly
    what road_point returns, rolling forward, backward, and jumping."""
    rng = np.random.default_rng(5)
    x = np.sort(rng.uniform(0, 10, 300))
    road = Road(lib, write(tmp_path / "near.csv", x, rng.normal(0, 0.02, 300), rng.uniform(0.3, 1.2, 300)))
    for xq in np.concatenate([np.arange(-0.5, 10.5, 0.003), np.arange(10.5, -0.5, -0.007), rng.uniform(-1, 11, 500),
                              x[::7]]):
        assert road.point_near(xq) == road.point(xq), xq
    road.free()


def test_point_lookup_is_linear_interpolation(lib, tmp_path):
    """z and friction by np.interp (flat beyond the ends), slope of the segment (0 outside)."""
    rng = np.random.default_rng(3)
    x = np.sort(rng.uniform(0, 10, 200))
    z = rng.normal(0, 0.02, 200)
    mu = rng.uniform(0.3, 1.2, 200)
    road = Road(lib, write(tmp_path / "mu.csv", x, z, mu))
    assert road.status == 0 and lib.road_points(road.ptr) == 200
    for xq in np.concatenate([rng.uniform(-1, 11, 300), x[:5]]):
        zq, sq, mq = road.point(xq)
        assert zq == pytest.approx(np.interp(xq, x, z), abs=1e-12)
        assert mq == pytest.approx(np.interp(xq, x, mu), abs=1e-12)
        i = np.searchsorted(x, xq, side="right") - 1
        s_ref = (z[i + 1] - z[i]) / (x[i + 1] - x[i]) if 0 <= i < len(x) - 1 and xq > x[0] else 0.0
        assert sq == pytest.approx(s_ref, rel=1e-12, abs=1e-12)
    road.free()
    # no road: the flat road z = 0, friction 1
    zq, sq, mq = Road.point(type("N", (), {"lib": lib, "ptr": None})(), 3.0)
    assert (zq, sq, mq) == (0.0, 0.0, 1.0)


@pytest.mark.parametrize("content, needle", [
    (None, "cannot open"),
    ("# bad\n0 0\n1 abc\n", "line 3"),
    ("0 0\n1 0.01\n1 0.02\n", "line 3: x = 1 m is not greater"),
    ("0 0\n2 0.01\n1 0.02\n", "line 3"),
    ("0 0 1\n1 0.01\n", "line 2: 2 columns"),
    ("0 0\n1\n", "line 2: expected 2 or 3 numbers"),
    ("0 0 1 2\n", "line 1: expected 2 or 3 numbers"),
    ("0 0\n1 nan\n", "line 2: values must be finite"),
    ("0 0 1\n1 0 -0.5\n", "line 2: values must be finite and the friction scale >= 0"),
    ("0 0\n1 0.5x\n", "line 2"),
    ("# only comments\n\n", "no data"),
    ("", "no data"),
    ("0 " + "0" * 5000 + "\n", "line 1: longer than"),
])
def test_malformed_files_are_rejected_with_the_line(lib, tmp_path, content, needle):
    path = tmp_path / "road.csv"
    if content is not None:
        path.write_text(content)
    road = Road(lib, path)
    assert road.status == -1 and not road.ptr
    assert needle in road.msg


def test_accepted_formats(lib, tmp_path):
    """Commas, semicolons, tabs, CRLF line ends, trailing comments and exponents all read the same."""
    path = tmp_path / "ok.csv"
    path.write_bytes(b"# header\r\n0,0\r\n1;1e-2 # a comment\r\n2\t0.02\r\n\r\n3 , 3E-2\r\n")
    road = Road(lib, path)
    assert road.status == 0, road.msg
    assert lib.road_points(road.ptr) == 4
    assert road.point(2.5)[0] == pytest.approx(0.025, abs=1e-15)
    assert "4 points from x = 0 to 3 m" in road.msg
    road.free()
