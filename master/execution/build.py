"""Compile the stepping loop (kernel.c) into a shared library: what make, the package build and a
first run without either call.  Standard library only (setup.py imports it before any dependency)."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "kernel.c"
LIBRARY = HERE / "_kernel.so"
# as the FMUs (models_src/build_fmu.py): -O3 and no errno from libm, no reassociation or contraction
CFLAGS = ["-std=c99", "-O3", "-fno-math-errno", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror",
          "-fvisibility=hidden", "-ffp-contract=off", "-D_POSIX_C_SOURCE=199309L"]


def build(target: Path = LIBRARY, cc: str | None = None) -> Path:
    """Compile kernel.c into target (atomically: a half-written library is never left)."""
    cc = cc or os.environ.get("CC", "cc")
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + f".{os.getpid()}.tmp")
    subprocess.run([cc, *CFLAGS, str(SOURCE), "-o", str(tmp), "-lm"], check=True, capture_output=True, text=True)
    tmp.replace(target)
    return target
