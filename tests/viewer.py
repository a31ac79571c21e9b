"""Helpers for the browser tests: run viewer/check.mjs (the Foxglove Studio web app in headless
Chromium) and measure what its 3D panel drew."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from replay.derive import OBSTACLE, PALETTE, RANGE_BANDS

ROOT = Path(__file__).resolve().parent.parent
VIEWER = ROOT / "viewer"


def chromium() -> str:
    """The Chromium the browser test drives; fails (never skips) when it or the viewer is missing."""
    exe = os.environ.get("CHROMIUM") or shutil.which("chromium") or ""
    if not exe:
        pytest.fail("chromium not found: run `make viewer` (installs Debian's chromium and viewer/node_modules)")
    if not (VIEWER / "node_modules" / ".installed").exists() or not shutil.which("node"):
        pytest.fail("viewer/node_modules missing (or no node): run `make viewer`")
    return exe


def open_in_viewer(items: list[dict], out: Path, timeout_s: float = 600.0) -> list[dict]:
    """Open each item (a ``log`` + ``layout``, or a ``ws`` URL) in the viewer; its Problems and screenshots."""
    out.mkdir(parents=True, exist_ok=True)
    spec = out / "spec.json"
    spec.write_text(json.dumps({"out": str(out), "chromium": chromium(), "items": items}))
    proc = subprocess.run(["node", str(VIEWER / "check.mjs"), str(spec)], capture_output=True, text=True,
                          timeout=timeout_s, check=False)
    assert proc.returncode == 0, f"check.mjs failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    return json.loads(proc.stdout)["results"]


def _rgb(hex_rgb: str) -> np.ndarray:
    h = hex_rgb.lstrip("#")
    return np.array([int(h[i : i + 2], 16) for i in (0, 2, 4)], dtype=float)


def _near(img: np.ndarray, rgb: np.ndarray, tol: float) -> np.ndarray:
    return np.abs(img - rgb).sum(axis=2) <= tol


def scene_pixels(png: Path, n_robots: int) -> dict[str, int]:
    """Pixels of the 3D panel screenshot in each scene colour: obstacles, each robot body, sonar cones.

    Sonar cones are translucent: their colour is the band's blended over the panel background
    (the screenshot's most common colour).
    """
    import matplotlib.image as mpimg

    img = np.asarray(mpimg.imread(png))[..., :3] * 255.0
    flat = img.reshape(-1, 3).round().astype(int)
    colours, counts = np.unique(flat, axis=0, return_counts=True)
    bg = colours[counts.argmax()].astype(float)
    grey = _rgb("#6e6e6e") * OBSTACLE.a + bg * (1 - OBSTACLE.a)
    out = {"obstacles": int(_near(img, grey, 36).sum())}
    for i in range(n_robots):
        out[f"robot{i}"] = int(_near(img, _rgb(PALETTE[i]), 60).sum())
    sonar = np.zeros(img.shape[:2], dtype=bool)
    for hex_rgb, _top, a in RANGE_BANDS:
        sonar |= _near(img, _rgb(hex_rgb) * a + bg * (1 - a), 24)
    out["sonar"] = int(sonar.sum())
    return out
