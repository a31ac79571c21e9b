"""Run in a subprocess under one CPU-dispatch setting: what the deterministic path produces there.

``python -m tests.numerics_probe OUT.json [--record DIR]`` writes a JSON report:
- ``resim``: sha256 of every golden log re-simulated in process (``replay.resim``);
- ``golden``: sha256 of every golden file as checked in;
- ``trig``: a hash of ``fleetmath.trig`` over fixed inputs (must not move with the setting);
- ``numpy_simd`` and ``libm``: hashes of ``np.exp`` on an array and of ``math.sin`` over the same
  inputs, which do move with the setting on a CPU that has the features: they show the setting
  really changed the code that ran (tests/test_cpu_dispatch.py).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import struct
import sys
from pathlib import Path

import numpy as np

from fleetmath import trig
from replay.golden import GOLDEN, golden_path
from replay.resim import outside_inputs, resim
from replay.spec import load_spec


def _inputs() -> list[float]:
    # Fixed, spread inputs without any generator: k * 0.00137 - 40 for k < 60000.
    return [k * 0.00137 - 40.0 for k in range(60_000)]


def _hash_floats(values: list[float]) -> str:
    return hashlib.sha256(struct.pack(f"<{len(values)}d", *values)).hexdigest()[:16]


def report() -> dict[str, object]:
    """Everything the dispatch test compares, under the current process's settings."""
    xs = _inputs()
    out: dict[str, object] = {
        "trig": _hash_floats([v for x in xs for v in (trig.sin(x), trig.cos(x), trig.atan2(x, 1.3))]),
        "libm": _hash_floats([v for x in xs for v in (math.sin(x), math.cos(x), math.atan2(x, 1.3))]),
        "numpy_simd": _hash_floats(np.exp(np.array(xs) * 0.25).tolist()),
        "resim": {},
        "golden": {},
    }
    for name in sorted(GOLDEN):
        path = golden_path(name)
        spec = load_spec(path)
        buf = io.BytesIO()
        resim(spec, buf, outside_inputs(str(path), spec.ns, spec.scenario.dt_s))
        out["resim"][name] = hashlib.sha256(buf.getvalue()).hexdigest()  # type: ignore[index]
        out["golden"][name] = hashlib.sha256(path.read_bytes()).hexdigest()  # type: ignore[index]
    return out


if __name__ == "__main__":
    Path(sys.argv[1]).write_text(json.dumps(report(), indent=1))
