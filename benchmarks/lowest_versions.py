"""Same bytes with the lowest dependency versions pyproject.toml allows (by hand; prints JSON).

Builds a venv (default ``/tmp/pf-lowest``) with the lowest allowed release of every runtime
dependency, then, in it and in the current interpreter, runs ``tests.numerics_probe`` (every
golden log re-simulated in process) and encodes 200,000 floats of every magnitude with msgspec.
Prints the versions on each side and whether the bytes agree.

    python benchmarks/lowest_versions.py [--venv DIR] [--python python3.11]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LOWEST = ["numpy==1.26.0", "msgspec==0.18.0", "mcap==1.2.1", "scipy==1.11.1", "eclipse-zenoh==1.0.0",
          "matplotlib==3.8.0", "pyserial==3.5", "tqdm==4.66.0"]
"""The lower bound of every runtime dependency in pyproject.toml (scipy 1.11.0 is yanked; mcap 1.2.0 was never
released, so 1.2.1 and 1.11.1 are the lowest installable)."""

FLOATS = """
import hashlib, json, random, sys
import msgspec, numpy
r = random.Random(11)
xs = [r.uniform(-1, 1) * 10.0 ** r.randint(-30, 30) for _ in range(100000)]
xs += [r.uniform(-10, 10) for _ in range(100000)] + [0.1 * k for k in range(1000)] + [-0.0, 0.0, 1e-320]
print(json.dumps({"msgspec": msgspec.__version__, "numpy": numpy.__version__,
                  "floats": hashlib.sha256(msgspec.json.encode(xs)).hexdigest()}))
"""


def _probe(python: str) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "probe.json"
        subprocess.run([python, "-m", "tests.numerics_probe", str(out)], cwd=ROOT, check=True,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
        probe = json.loads(out.read_text())
    floats = subprocess.run([python, "-c", FLOATS], cwd=ROOT, check=True, capture_output=True, text=True,
                            env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    probe.update(json.loads(floats.stdout))
    return probe


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--venv", default="/tmp/pf-lowest", help="where to build the venv (default: %(default)s)")
    ap.add_argument("--python", default=sys.executable, help="interpreter for the venv (default: this one)")
    a = ap.parse_args()
    venv = Path(a.venv)
    if not (venv / "bin" / "python").exists():
        subprocess.run([a.python, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", *LOWEST], check=True)
    low, cur = _probe(str(venv / "bin" / "python")), _probe(sys.executable)
    same_resim = low["resim"] == cur["resim"] == cur["golden"]
    print(json.dumps({
        "lowest": {"numpy": low["numpy"], "msgspec": low["msgspec"], "pins": LOWEST},
        "current": {"numpy": cur["numpy"], "msgspec": cur["msgspec"]},
        "golden_resim_identical": same_resim,
        "resim_lowest": low["resim"], "golden": cur["golden"],
        "msgspec_float_bytes_identical": low["floats"] == cur["floats"],
        "trig_identical": low["trig"] == cur["trig"],
        "numpy_exp_identical": low["numpy_simd"] == cur["numpy_simd"],
    }, indent=1))
    return 0 if same_resim and low["floats"] == cur["floats"] else 2


if __name__ == "__main__":
    raise SystemExit(main())
