"""Same bytes whatever code the CPU dispatch picks (docs/NUMERICS.md, item 3 of the contract).

Every golden log is re-simulated, and the diamond is recorded afresh with ``fleet up``, in
subprocesses whose numpy runs with its AVX-512 (and AVX2) kernels turned off through
``NPY_DISABLE_CPU_FEATURES`` and whose glibc libm runs its non-FMA builds through
``GLIBC_TUNABLES``. Everything must equal the checked-in goldens byte for byte. Both settings
only lower the SIMD level, so they are safe on any CPU. ``OPENBLAS_CORETYPE`` is never touched:
the AST guard (tests/test_numeric_contract.py) keeps BLAS off the deterministic path instead.

Each setting must also be shown to bite: on a CPU with AVX-512, ``np.exp`` of an array must give
other bits without it, and on a CPU with FMA, ``math.sin`` must give other bits without it.
Otherwise identical goldens would prove nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from replay.golden import GOLDEN, golden_path, record
from tests.conftest import ROOT

try:  # numpy >= 2
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
except ImportError:  # numpy 1.26
    from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__  # type: ignore[no-redef]

_AVX512_MARKS = ("512", "X86_V4")
NO_AVX512 = " ".join(f for f in __cpu_dispatch__ if any(m in f for m in _AVX512_MARKS))
"""numpy's AVX-512 dispatch targets (numpy 2: X86_V4, AVX512_ICL, AVX512_SPR; 1.26: AVX512F, AVX512_SKX...)."""
BASELINE = " ".join(__cpu_dispatch__)
"""Every dispatch target: numpy runs its baseline (SSE4.2 level) code only."""
GLIBC_NO_FMA = "glibc.cpu.hwcaps=-AVX2_Usable,-FMA_Usable,-AVX2,-FMA,-FMA4"
"""glibc's libm then loads its generic (SSE2) sin, cos, atan2, exp, log, pow instead of the FMA ones."""

SETTINGS = {
    "default": {},
    "numpy-no-avx512": {"NPY_DISABLE_CPU_FEATURES": NO_AVX512},
    "numpy-baseline": {"NPY_DISABLE_CPU_FEATURES": BASELINE},
    "glibc-no-fma": {"GLIBC_TUNABLES": GLIBC_NO_FMA},
    "numpy-baseline+glibc-no-fma": {"NPY_DISABLE_CPU_FEATURES": BASELINE, "GLIBC_TUNABLES": GLIBC_NO_FMA},
}


def _env(extra: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NPY_DISABLE_CPU_FEATURES", "GLIBC_TUNABLES")}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def probes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    out = {}
    for name, extra in SETTINGS.items():
        path = tmp_path_factory.mktemp("probe") / f"{name}.json"
        proc = subprocess.run([sys.executable, "-m", "tests.numerics_probe", str(path)], cwd=ROOT, env=_env(extra),
                              capture_output=True, text=True, timeout=300, check=False)
        assert proc.returncode == 0, f"{name}: {proc.stderr}"
        out[name] = json.loads(path.read_text())
    return out


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_resim_of_every_golden_is_byte_identical_under(setting: str, probes: dict[str, dict]) -> None:
    probe = probes[setting]
    assert set(probe["resim"]) == set(GOLDEN)
    for name in GOLDEN:
        assert probe["resim"][name] == probe["golden"][name], f"{name} differs under {setting}"


def test_fleetmath_trig_gives_the_same_bits_under_every_setting(probes: dict[str, dict]) -> None:
    assert len({p["trig"] for p in probes.values()}) == 1


def test_each_setting_really_changes_the_code_that_runs(probes: dict[str, dict]) -> None:
    # Without this, identical bytes could mean the environment variables did nothing.
    default = probes["default"]
    if __cpu_features__.get("AVX512F") and NO_AVX512:
        assert probes["numpy-no-avx512"]["numpy_simd"] != default["numpy_simd"]
    if __cpu_features__.get("FMA3"):
        assert probes["glibc-no-fma"]["libm"] != default["libm"]
    # The baseline setting lowers numpy at least as far as no-AVX512 does.
    if __cpu_features__.get("AVX512F") and NO_AVX512:
        assert probes["numpy-baseline"]["numpy_simd"] != default["numpy_simd"]


def test_fresh_recordings_under_lowered_simd_equal_the_golden(tmp_path: Path) -> None:
    golden = golden_path("diamond").read_bytes()
    digests = {}
    for setting in ("numpy-no-avx512", "numpy-baseline+glibc-no-fma"):
        log = record("diamond", GOLDEN["diamond"], tmp_path / f"{setting}.mcap", env=_env(SETTINGS[setting]))
        digests[setting] = hashlib.sha256(log.read_bytes()).hexdigest()
        assert log.read_bytes() == golden, f"fleet up diamond under {setting} differs from the golden"
    assert len(set(digests.values())) == 1
