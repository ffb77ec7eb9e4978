"""The common FMI glue, checked on the oscillator test model against its analytic solution."""
from __future__ import annotations

import ctypes
import math
import re
import struct
import sys

import pytest

from conftest import ROOT
from fmi_hostile import field_offsets
from fmi_hostile_worker import CHECKSUM_OFFSET, HEADER_SIZE, fnv1a
from master.execution.fmi import FMU, FMUError

sys.path.insert(0, str(ROOT / "models_src"))
import fmugen  # noqa: E402


@pytest.fixture
def osc(oscillator_fmu):
    fmu = FMU(oscillator_fmu)
    made = []

    def make(name="osc", **params):
        inst = fmu.instantiate(name)
        made.append(inst)
        if params is not None:
            inst.initialize(params)
        return inst
    yield make
    for i in made:
        i.free()
    fmu.cleanup()


def omega(k=400.0, m=1.0):
    return math.sqrt(k / m)


def test_matches_analytic_solution(osc):
    o = osc()
    t, h = 0.0, 1e-3
    for _ in range(1000):
        o.step(t, h)
        t += h
    # undamped free vibration x0 cos(w t); RK4 at 0.25 ms sub-steps is accurate to ~1e-9
    assert o.get("x") == pytest.approx(0.01 * math.cos(omega() * 1.0), abs=1e-8)


@pytest.mark.parametrize("steps", [[1e-3] * 10, [7e-4, 1e-3, 2.3e-3, 1e-5, 5e-4], [0.01]])
def test_substeps_end_exactly_at_each_communication_point(osc, steps):
    o = osc(internal_step=3e-4)
    t, expected_substeps = 0.0, 0
    for h in steps:
        o.step(t, h)
        t += h
        n = math.ceil(h / 3e-4 - 1e-9)
        expected_substeps += n
        assert o.get("last_substep") == pytest.approx(h / n, rel=1e-12)  # equal sub-steps <= internal_step
        last = ctypes.c_double()
        o.function("fmi2GetRealStatus")(o.component, 2, ctypes.byref(last))  # fmi2LastSuccessfulTime
        assert last.value == pytest.approx(t, abs=1e-15)
    assert o.get("substeps") == expected_substeps
    # and the state is the analytic one, whatever the communication steps were
    assert o.get("x") == pytest.approx(0.01 * math.cos(omega() * t), abs=1e-8)


def test_wrong_state_calls_are_errors_with_a_message(oscillator_fmu):
    fmu = FMU(oscillator_fmu)
    o = fmu.instantiate("early")
    try:
        with pytest.raises(FMUError) as e:
            o.step(0.0, 1e-3)  # before initialization
        assert "must not be called in state 'instantiated'" in "\n".join(e.value.log)
    finally:
        o.free()
        fmu.cleanup()


def test_error_state_refuses_further_steps(osc):
    o = osc()
    with pytest.raises(FMUError):
        o.set("x", 1.0)  # an output cannot be set
    assert "cannot be set" in o.log[-1]
    with pytest.raises(FMUError):
        o.step(0.0, 1e-3)
    assert "state 'error'" in o.log[-1]


def test_out_of_range_input_is_refused_with_range(osc):
    o = osc()
    with pytest.raises(FMUError):
        o.set("force", 2e4)
    assert "force = 20000 N is outside the valid range [-10000, 10000]" in o.log[-1]


def test_bad_parameter_is_refused_at_exit_initialization(osc):
    with pytest.raises(FMUError) as e:
        osc(mass=-1.0)
    assert e.value.call == "fmi2ExitInitializationMode"
    assert "parameter mass = -1 kg is outside the valid range >= 1e-06" in "\n".join(e.value.log)


def test_nan_input_is_refused(osc):
    o = osc()
    with pytest.raises(FMUError):
        o.set("force", float("nan"))
    assert "not a finite number" in o.log[-1]


def test_fixed_parameter_cannot_change_during_stepping_but_tunable_can(osc):
    o = osc()
    o.set("damping", 3.0)
    with pytest.raises(FMUError):
        o.set("stiffness", 1.0)


def test_fmu_state_get_set_restores_exactly(osc):
    o = osc()
    t, h = 0.0, 1e-3
    for _ in range(300):
        o.step(t, h)
        t += h
    state = o.get_state()
    for _ in range(200):
        o.step(t, h)
        t += h
    x_end = o.get("x")
    o.set_state(state)
    t = 0.3
    for _ in range(200):
        o.step(t, h)
        t += h
    assert o.get("x") == x_end
    o.free_state(state)


def test_serialized_state_continues_in_another_instance(osc):
    a, b = osc("a"), osc("b", x0=0.5)
    t, h = 0.0, 1e-3
    for _ in range(250):
        a.step(t, h)
        t += h
    data = a.serialize_state(a.get_state())
    b.set_state(b.deserialize_state(data))
    for _ in range(100):
        a.step(t, h)
        b.step(t, h)
        t += h
    assert a.get("x") == b.get("x") and a.get("v") == b.get("v")


def test_two_instances_are_independent(osc):
    a, b = osc("a", stiffness=100.0), osc("b", stiffness=900.0)
    t, h = 0.0, 1e-3
    for _ in range(500):
        a.step(t, h)
        b.step(t, h)
        t += h
    assert a.get("x") == pytest.approx(0.01 * math.cos(10.0 * 0.5), abs=1e-8)
    assert b.get("x") == pytest.approx(0.01 * math.cos(30.0 * 0.5), abs=1e-8)


def test_model_error_during_step_is_reported(osc):
    o = osc(fail_at=0.0105)
    t, h = 0.0, 1e-3
    with pytest.raises(FMUError) as e:
        for _ in range(100):
            o.step(t, h)
            t += h
    assert e.value.call == "fmi2DoStep"
    assert any("test failure requested" in line for line in e.value.log)
    assert t == pytest.approx(0.010)


def test_unknown_log_category_is_an_error(osc):
    o = osc()
    cats = (ctypes.c_char_p * 1)(b"noSuchCategory")
    assert o.function("fmi2SetDebugLogging")(o.component, 1, 1, cats) == 3
    assert "unknown log category" in o.log[-1]


def test_reset_returns_to_start_values(osc):
    o = osc()
    t, h = 0.0, 1e-3
    for _ in range(10):
        o.step(t, h)
        t += h
    assert o.function("fmi2Reset")(o.component) == 0  # fmi2OK
    o.initialize()
    assert o.get("x") == pytest.approx(0.01) and o.get("substeps") == 0


def test_infinite_parameter_is_refused_at_initialization(osc):
    with pytest.raises(FMUError) as e:
        osc(x0=float("inf"))
    assert "parameter x0 = inf is not a finite number" in "\n".join(e.value.log)


# ---------------------------------------------------------------- hostile callers (issue 17)

def raw(o, name):
    return o.function(name)


def test_null_argument_is_an_error_naming_function_and_argument(osc):
    o = osc()
    vr = (ctypes.c_uint * 1)(0)
    assert raw(o, "fmi2GetReal")(o.component, vr, 1, None) == 3
    assert o.log[-1].endswith("fmi2GetReal: argument value is NULL")
    with pytest.raises(FMUError):  # and the instance is in the error state
        o.step(0.0, 1e-3)
    assert "state 'error'" in o.log[-1]


@pytest.mark.parametrize("t, h, message", [
    (float("nan"), 1e-3, "communication point nan is not a finite number"),
    (0.0, float("inf"), "communication step size inf must be a finite number >= 0"),
    (0.0, float("nan"), "communication step size nan must be a finite number >= 0"),
    (0.0, -1e-3, "communication step size -0.001 must be a finite number >= 0"),
    (0.0, 1e300, "a step to 1e+300 s goes beyond +-1e+09 s"),
])
def test_non_finite_or_huge_steps_are_refused(osc, t, h, message):
    o = osc()
    with pytest.raises(FMUError) as e:
        o.step(t, h)
    assert message in "\n".join(e.value.log)


def test_substeps_are_bounded_without_converting_huge_counts(osc):
    """1e6 sub-steps of the shortest internal step (1e-7 s) are taken, one more is refused."""
    o = osc(internal_step=1e-7)
    o.step(0.0, 0.1)  # ceil(0.1 / 1e-7) = 1e6 sub-steps, the limit
    assert o.get("substeps") == 1_000_000
    # RK4 at 1e-7 s: truncation ~1e-28, rounding over 1e6 steps ~1e-10 relative
    assert o.get("x") == pytest.approx(0.01 * math.cos(omega() * 0.1), abs=1e-9)
    with pytest.raises(FMUError) as e:
        o.step(0.1, 0.1 + 3e-7)
    assert "more than 1000000: use shorter communication steps" in "\n".join(e.value.log)


def test_status_ok_means_finite_outputs(osc):
    """The oscillator's x turns NaN after nan_at: the step that produces it is an error naming x."""
    o = osc(nan_at=0.0025)
    t, h = 0.0, 1e-3
    o.step(t, h)
    t += h
    o.step(t, h)
    t += h
    assert math.isfinite(o.get("x"))
    with pytest.raises(FMUError) as e:
        o.step(t, h)
    assert "fmi2DoStep: output x = nan at t = 0.003 s is not a finite number" in "\n".join(e.value.log)


def serialized(o):
    return bytearray(o.serialize_state(o.get_state()))


def set_checksum(data: bytearray) -> None:
    data[CHECKSUM_OFFSET:CHECKSUM_OFFSET + 4] = fnv1a(bytes(data[HEADER_SIZE:])).to_bytes(4, "little")


@pytest.fixture(scope="module")
def osc_offsets(tmp_path_factory):
    return field_offsets(ROOT / "tests" / "models" / "oscillator", {"v.mass", "s.substeps", "time"},
                         tmp_path_factory.mktemp("offsets"))


@pytest.mark.parametrize("field, fmt, value, message", [
    ("v.mass", "<d", -1.0, "parameter mass = -1 kg is outside the valid range >= 1e-06"),
    ("s.substeps", "<i", -5, "FMU state: substeps = -5 is outside [0, 1073741823]"),
    ("time", "<d", float("inf"), "FMU state: time inf / start time 0 must be finite"),
])
def test_invalid_restored_state_is_refused_and_changes_nothing(osc, osc_offsets, field, fmt, value, message):
    a, twin = osc("a"), osc("twin")
    t, h = 0.0, 1e-3
    for _ in range(50):
        a.step(t, h)
        twin.step(t, h)
        t += h
    good = a.get_state()
    data = serialized(a)
    struct.pack_into(fmt, data, HEADER_SIZE + osc_offsets[field], value)
    set_checksum(data)  # a consistent header: only the content check can refuse it
    bad = a.deserialize_state(bytes(data))
    x_before = a.get("x")
    with pytest.raises(FMUError):
        a.set_state(bad)
    log = "\n".join(a.log)
    assert message in log and "the instance's variables and model state are unchanged" in log
    assert a.get("x") == x_before  # readable in the error state, unchanged
    a.set_state(good)  # a valid state brings it back to stepping
    for _ in range(50):
        a.step(t, h)
        twin.step(t, h)
        t += h
    assert a.get("x") == twin.get("x") and a.get("substeps") == twin.get("substeps")


@pytest.mark.parametrize("offset, value, message", [
    (0, b"X", "magic bytes differ"),
    (80, (7).to_bytes(4, "little"), "state format version 7, this FMU reads version 2"),
    (9, b"?", "the state belongs to the model with instantiation token"),
    (72, (1).to_bytes(8, "little"), "state payload of 1 bytes"),
    (200, b"\xff", "does not match"),  # a payload byte: the checksum
])
def test_deserialize_names_the_header_field_that_fails(osc, offset, value, message):
    o = osc()
    data = serialized(o)
    data[offset:offset + len(value)] = value
    with pytest.raises(FMUError):
        o.deserialize_state(bytes(data))
    assert message in o.log[-1]


def test_truncated_state_is_refused(osc):
    o = osc()
    data = serialized(o)
    with pytest.raises(FMUError):
        o.deserialize_state(bytes(data[:-1]))
    assert f"{len(data) - 1} bytes given, the header says {len(data)}" in o.log[-1]


def test_state_from_before_initialization(oscillator_fmu):
    """It can be restored before exit initialization, not into a stepping instance."""
    fmu = FMU(oscillator_fmu)
    a = fmu.instantiate("a")
    try:
        early = a.get_state()
        a.initialize()
        with pytest.raises(FMUError):
            a.set_state(early)
        assert "taken before initialization" in a.log[-1]
        assert a.function("fmi2Reset")(a.component) == 0
        a.set_state(early)  # instantiated again: fine
        a.initialize()
        assert a.get("x") == pytest.approx(0.01)
    finally:
        a.free()
        fmu.cleanup()


@pytest.mark.parametrize("model", sorted(p.parent.name for p in (ROOT / "models_src").glob("*/variables.toml")))
def test_real_outputs_lead_the_variable_struct_in_table_order(model):
    """The glue checks the outputs after each step as the first doubles of ModelData and names the i-th
    non-finite one by model_real_outputs[i]: the generated struct must start with exactly the Real
    outputs, in the order of that list (the C side asserts that they sit side by side)."""
    t = fmugen.load_table(ROOT / "models_src" / model)
    header, source = fmugen.model_vars_h(t), fmugen.model_vars_c(t)
    fields = re.findall(r"^    (\w+) (\w+)(?:\[GLUE_STRING_MAX\])?; /\*", header.split("typedef struct {")[1], re.M)
    listed = [int(i) for i in re.search(r"model_real_outputs\[\] = \{([^}]*)\}", source).group(1).split(",")]
    n = int(re.search(r"model_n_real_outputs = (\d+);", source).group(1))
    outputs = [t.variables[i].name for i in listed[:n]]
    assert [name for _, name in fields[:n]] == outputs
    assert all(ctype == "double" for ctype, _ in fields[:n])
    assert outputs == [v.name for v in t.variables if v.type == "Real" and v.causality == "output"]
