"""Compare CPU-dispatch settings by hand (prints JSON; not a test).

For every setting below, in a subprocess: re-simulate every golden log (``tests.numerics_probe``)
and hash ``fleetmath.trig``, libm and numpy transcendentals over fixed inputs. Also counts, over
200,000 inputs, how many results of each libm function differ between glibc's FMA and generic
builds. Settings: OpenBLAS kernels (``OPENBLAS_CORETYPE``: only here, never in tests or CI),
numpy without AVX-512 / at baseline (``NPY_DISABLE_CPU_FEATURES``), glibc without FMA
(``GLIBC_TUNABLES``).

    python benchmarks/numerics.py [--tree DIR]   # DIR: another checkout to probe the same way
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.test_cpu_dispatch import BASELINE, GLIBC_NO_FMA, NO_AVX512  # noqa: E402

SETTINGS: dict[str, dict[str, str]] = {
    "default": {},
    **{f"openblas-{k}": {"OPENBLAS_CORETYPE": k} for k in ("Prescott", "Nehalem", "Haswell", "SkylakeX", "Cooperlake")},
    "numpy-no-avx512": {"NPY_DISABLE_CPU_FEATURES": NO_AVX512},
    "numpy-baseline": {"NPY_DISABLE_CPU_FEATURES": BASELINE},
    "glibc-no-fma": {"GLIBC_TUNABLES": GLIBC_NO_FMA},
}
LIBM_DIFF = """
import json, math, random, sys
r = random.Random(1); xs = [r.uniform(-10, 10) for _ in range(200000)]
fs = {"sin": math.sin, "cos": math.cos, "tan": math.tan, "exp": math.exp, "atan": math.atan,
      "atan2": lambda x: math.atan2(x, 1.3), "pow": lambda x: abs(x) ** 1.37, "sq": lambda x: x ** 2,
      "log": lambda x: math.log(abs(x) + 1e-3), "hypot": lambda x: math.hypot(x, 1.3)}
print(json.dumps({k: [f(x).hex() for x in xs] for k, f in fs.items()}))
"""


def _clean_env(extra: dict[str, str]) -> dict[str, str]:
    drop = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "NPY_DISABLE_CPU_FEATURES", "GLIBC_TUNABLES")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(extra)
    return env


def probe(tree: Path, extra: dict[str, str]) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "p.json"
        env = _clean_env(extra)
        env["PYTHONPATH"] = str(tree)
        subprocess.run([sys.executable, "-m", "tests.numerics_probe", str(out)], cwd=tree, env=env, check=True)
        return json.loads(out.read_text())


def libm_differences() -> dict[str, int]:
    runs = [json.loads(subprocess.run([sys.executable, "-c", LIBM_DIFF], env=_clean_env(e), check=True,
                                      capture_output=True, text=True).stdout)
            for e in ({}, {"GLIBC_TUNABLES": GLIBC_NO_FMA})]
    return {k: sum(a != b for a, b in zip(runs[0][k], runs[1][k], strict=True)) for k in runs[0]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", type=Path, default=ROOT, help="checkout to probe (default: this one)")
    a = ap.parse_args()
    rows = {}
    for name, extra in SETTINGS.items():
        p = probe(a.tree, extra)
        rows[name] = {"goldens_identical": p["resim"] == p["golden"], "trig": p["trig"], "libm": p["libm"],
                      "numpy_exp": p["numpy_simd"]}
    print(json.dumps({"settings": rows, "libm_fma_vs_generic_differences_of_200000": libm_differences()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
