"""Inputs and parameters of one instance of a recorded run, for fmu_cost.c (README.md).

Usage: python models_src/bench/fmu_inputs.py RUN_DIR INSTANCE OUT_PREFIX [--step S]

RUN_DIR is a run folder (``abscosim run ... --out RUN_DIR``) recorded at the base step of its
rate groups (``--output-interval 0.00025``): its resolved.toml gives the instance's parameters
and the connections into it, summary.json the execution order, result.parquet the recorded
outputs of the instances (and signals) that feed it.  Writes OUT_PREFIX.params (``name = value``
lines: the parameters, then the inputs at the start, which the master sets in initialization) and
OUT_PREFIX.csv (time, then the instance's connected inputs), one row per step of the instance,
with the values the master gave it for that step, so that fmu_cost replays the instance as it ran
in the system.  Prints the step to give fmu_cost.
"""
from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd


def source_column(src: str) -> str:
    """The result column of a connection's source: INSTANCE.VARIABLE, or SIGNAL.value."""
    inst, var = src.split(".", 1)
    return f"signals.{inst}" if var == "value" else src


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("instance")
    ap.add_argument("out_prefix")
    ap.add_argument("--step", type=float, help="communication interval (default: the instance's rate group)")
    a = ap.parse_args(argv)
    cfg = tomllib.loads((a.run_dir / "resolved.toml").read_text())
    order = json.loads((a.run_dir / "summary.json").read_text())["order"]
    inst = cfg["instances"][a.instance]
    step = a.step or cfg["rate_groups"][inst["group"]]
    base = min(cfg["rate_groups"].values())
    gauss_seidel = cfg.get("algorithm", "gauss-seidel") == "gauss-seidel"
    data = pd.read_parquet(a.run_dir / "result.parquet")
    time = data["time"].to_numpy()
    dt = time[1] - time[0]
    if abs(dt - base) > 1e-9 * base:
        print(f"error: the recording interval {dt:g} s is not the base step {base:g} s (record with "
              f"--output-interval {base:g})", file=sys.stderr)
        return 2
    # What the instance sees at its step from t (master/execution/kernel.c): a row at t holds the
    # outputs after the base step ending at t.  Gauss-Seidel: a source before the instance in the
    # execution order has already stepped at t (the row at t + base), a signal is evaluated at
    # t + step; later sources, and every source under Jacobi, as they were at t.
    shift = {}
    inputs = {}
    for c in cfg["connections"]:
        src, dst = (x.strip() for x in c.split("->"))
        d_inst, d_var = dst.split(".", 1)
        if d_inst != a.instance:
            continue
        s_inst, s_var = src.split(".", 1)
        if not gauss_seidel:
            lag = 0.0
        elif s_var == "value" and s_inst not in cfg["instances"]:
            lag = step
        else:
            lag = base if order.index(s_inst) < order.index(a.instance) else 0.0
        shift[d_var] = int(round(lag / dt))
        inputs[d_var] = data[source_column(src)].to_numpy(dtype=float)
    # the rows at the instance's communication points, each with a source row `shift` later
    k = np.rint((time - time[0]) / step)
    rows = np.flatnonzero(np.abs(time - time[0] - k * step) < 1e-9 * max(1.0, abs(time[-1])))
    rows = rows[rows + max(shift.values(), default=0) < len(time)]
    rows = rows[rows + round(step / dt) < len(time)]  # a step must end within the recording
    table = pd.DataFrame({"time": time[rows], **{n: v[rows + shift[n]] for n, v in inputs.items()}})
    table.to_csv(f"{a.out_prefix}.csv", index=False, float_format="%.17g")
    with open(f"{a.out_prefix}.params", "w") as f:
        f.write(f"# parameters of {a.instance} in {a.run_dir / 'resolved.toml'}\n")
        for name, value in inst.get("parameters", {}).items():
            value = ("true" if value else "false") if isinstance(value, bool) else value
            f.write(f"{name} = {value}\n")
        # the inputs of initialization: the connected outputs at the start, before any step
        f.write("# initial inputs, set in initialization mode as the master does\n")
        for name, v in inputs.items():
            f.write(f"{name} = {v[rows[0]]:.17g}\n")
    print(step)
    return 0


if __name__ == "__main__":
    sys.exit(main())
