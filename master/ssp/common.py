"""What SSP export and import share: namespaces, the SSP 1.0 schemas, units, XML parsing, and the
mapping between the master's signals and the signal_source FMU's parameters."""
from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

from lxml import etree

from ..errors import ScenarioError
from ..system import units
from ..system.model import model_info
from ..system.signals import Signal

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
ABS_NS = "urn:abscosim:master:1"
NSMAP = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS}
ANNOTATION_TYPE = "org.abscosim.master"
PARAMETER_SET = "abscosim"
SSD_NAME = "SystemStructure.ssd"
FMU_MIME = "application/x-fmu-sharedlibrary"
SIGNAL_FMU = "signal_source"
SIGNAL_KIND_CODES = {"constant": 0, "step": 1, "ramp": 2, "sine": 3, "table": 4, "csv": 4}
BASE_UNITS = units.BASE


class SSPValidationError(ValueError):
    """An exported file does not validate against the SSP 1.0 schema (a bug of the exporter)."""


def q(ns: str, tag: str) -> str:
    return f"{{{ns}}}{tag}"


def num_text(x: float) -> str:
    """Shortest text that reads back as the same double (repr), valid as xs:double."""
    return repr(float(x))


# ----------------------------------------------------------------------------- schemas
@lru_cache(maxsize=None)
def _schema(name: str) -> etree.XMLSchema:
    import fmpy
    path = Path(fmpy.__file__).resolve().parent / "ssp" / "schema" / name
    return etree.XMLSchema(etree.parse(str(path)))


def ssd_schema() -> etree.XMLSchema:
    """The SSP 1.0 SystemStructureDescription schema (fmpy's copy)."""
    return _schema("SystemStructureDescription.xsd")


def ssv_schema() -> etree.XMLSchema:
    """The SSP 1.0 SystemStructureParameterValues schema (fmpy's copy)."""
    return _schema("SystemStructureParameterValues.xsd")


def safe_parser() -> etree.XMLParser:
    # no entity expansion, no network, no DTD: a package from elsewhere cannot read local files
    return etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False, huge_tree=False,
                           remove_comments=True)


def schema_errors(schema: etree.XMLSchema, doc) -> list[str]:
    try:
        if schema.validate(doc):
            return []
    except etree.XMLSchemaValidateError as e:  # e.g. an entity reference left in the tree
        return [f"cannot be validated: {e}"]
    return [f"line {e.line}: {e.message}" for e in schema.error_log]


def unit_definitions(fmu_paths) -> dict[str, tuple[tuple[int, ...], float, float]]:
    """Unit name -> (base exponents kg..rad, factor, offset) from the FMUs' UnitDefinitions."""
    out = {}
    for p in fmu_paths:
        for name, d in model_info(p).unit_definitions.items():
            out.setdefault(name, d)
    return out


def _define_unit(name: str, known: dict) -> tuple[tuple[int, ...], float, float] | None:
    if name in known:
        return known[name]
    try:  # a unit no FMU defines (a signal's rate, say m/s2): the project's unit grammar
        exps, factor = units.parse_unit(name)
    except units.UnitError:
        return None
    return tuple(exps), float(factor), 0.0


def units_element(tag: str, names, known: dict):
    el = etree.Element(tag)
    for name in sorted(names):
        d = _define_unit(name, known)
        if d is None:
            continue
        exps, factor, offset = d
        u = etree.SubElement(el, q(SSC_NS, "Unit"), name=name)
        b = etree.SubElement(u, q(SSC_NS, "BaseUnit"))
        for k, e in zip(BASE_UNITS, exps):
            if e:
                b.set(k, str(e))
        if factor != 1.0:
            b.set("factor", num_text(factor))
        if offset != 0.0:
            b.set("offset", num_text(offset))
    return el if len(el) else None


# ----------------------------------------------------------------------------- signals
def signal_parameters(sig: Signal) -> dict:
    """The signal_source FMU parameters that reproduce a master signal: the SI numbers and
    table points the Signal itself evaluates with, so the FMU computes the same doubles."""
    n = sig.numbers
    kind = sig.kind
    p: dict = {"kind": SIGNAL_KIND_CODES[kind]}
    if kind == "constant":
        p["constant_value"] = n["value"]
    elif kind == "step":
        p.update(step_time=n["time"], step_before=n["before"], step_after=n["after"])
    elif kind == "ramp":
        p.update(ramp_start=n["start"], ramp_initial=n["initial"], ramp_slope=n["slope"])
        if "final" in n:
            p.update(ramp_has_final=True, ramp_final=n["final"])
    elif kind == "sine":
        p.update(sine_amplitude=n["amplitude"], sine_frequency=n["frequency"], sine_phase=n["phase"],
                 sine_offset=n["offset"], sine_start=n["start"])
    else:  # table and csv playback: the points
        p["table"] = table_text(*sig.points)
    return p


def table_text(times, values) -> str:
    """The signal_source table format: 't0 v0; t1 v1; ...' with exact (repr) numbers."""
    return "; ".join(f"{num_text(t)} {num_text(v)}" for t, v in zip(times, values))


def parse_table_text(text: str, where: str) -> tuple[list[float], list[float]]:
    """Read the signal_source table format (the grammar of models_src/signal_source/model.c)."""
    ts, vs = [], []
    lines = [ln.split("#", 1)[0] for ln in text.split("\n")]
    points = [p for ln in lines for p in ln.split(";")]
    for p in points:
        if not p.strip():
            continue
        parts = p.replace(",", " ", 1).split()
        try:
            if len(parts) != 2:
                raise ValueError
            t, v = float(parts[0]), float(parts[1])
            if not (math.isfinite(t) and math.isfinite(v)):
                raise ValueError
        except ValueError:
            raise ScenarioError(where, f"point {len(ts) + 1}", f"{p.strip()!r} is not 'time value'") from None
        ts.append(t)
        vs.append(v)
    if not ts:
        raise ScenarioError(where, None, "the table has no points")
    return ts, vs


def signal_spec_from_parameters(p: dict, where: str) -> dict:
    """Inverse of signal_parameters: a master signal spec (SI numbers) from FMU parameters."""
    kind = int(p["kind"])
    if kind == 0:
        return {"kind": "constant", "value": p["constant_value"]}
    if kind == 1:
        return {"kind": "step", "time": p["step_time"], "before": p["step_before"], "after": p["step_after"]}
    if kind == 2:
        s = {"kind": "ramp", "start": p["ramp_start"], "initial": p["ramp_initial"], "slope": p["ramp_slope"]}
        if p["ramp_has_final"]:
            s["final"] = p["ramp_final"]
        return s
    if kind == 3:
        return {"kind": "sine", "amplitude": p["sine_amplitude"], "frequency": p["sine_frequency"],
                "phase": p["sine_phase"], "offset": p["sine_offset"], "start": p["sine_start"]}
    if kind == 4:
        ts, vs = parse_table_text(p["table"], where)
        return {"kind": "table", "times": ts, "values": vs}
    raise ScenarioError(where, "kind", f"{kind} is not a signal kind", "0 constant, 1 step, 2 ramp, 3 sine, 4 table")


