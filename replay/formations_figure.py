"""docs/formations.png: the slots of every formation of fleetmath/formations.py, one panel per robot count.

``python -m replay.formations_figure [-o docs/formations.png]``. Drawn in the leader's frame with
forward up and left to the left, for a spacing of 1 m and the P3-DX body radius.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Circle as CirclePatch

from fleetmath.formations import FORMATIONS, slot_offsets
from replay.plot import COLORS

OUT = Path(__file__).resolve().parent.parent / "docs" / "formations.png"
RADIUS_M = 0.25


def panels(max_robots: int = 5) -> list[tuple[str, int, tuple[tuple[float, float], ...]]]:
    """(formation, robots, slots at d = 1 m) of every formation and robot count it takes, up to ``max_robots``."""
    out = []
    for name in FORMATIONS:
        if name == "column":  # the same table as line
            continue
        for n in range(2, max_robots + 1):
            try:
                out.append((name, n, slot_offsets(name, n, 1.0)))
            except ValueError:
                continue
    return out


def _panel(ax: plt.Axes, name: str, n: int, slots: tuple[tuple[float, float], ...]) -> None:
    ax.add_patch(CirclePatch((0.0, 0.0), RADIUS_M, color="0.15"))
    ax.annotate("", xy=(0.0, 0.75), xytext=(0.0, 0.0), arrowprops={"arrowstyle": "->", "lw": 1.5, "color": "0.15"})
    ax.text(0.32, 0.05, "L", fontsize=10, va="center", fontweight="bold")
    for i, (fwd, left) in enumerate(slots, start=1):
        x, y = -left, fwd  # forward up, left to the left
        ax.plot([0.0, x], [0.0, y], color="0.7", lw=0.8, ls=":", zorder=0)
        ax.add_patch(CirclePatch((x, y), RADIUS_M, fc="white", ec=COLORS[i % len(COLORS)], lw=2))
        ax.text(x, y, str(i), ha="center", va="center", fontsize=10)
    ax.set_title(f"{name}, {n} robots", fontsize=11)
    ax.set_xlim(-2.6, 2.6)
    ax.set_ylim(-4.5, 1.0)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.tick_params(labelsize=8)


def draw(out: Path, dpi: int = 100) -> int:
    """Write the figure; returns the number of panels."""
    items = panels()
    cols = 5
    rows = -(-len(items) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 3.1 * rows + 0.6), squeeze=False)
    for ax, (name, n, slots) in zip(axes.flat, items, strict=False):
        _panel(ax, name, n, slots)
    for ax in list(axes.flat)[len(items):]:
        ax.axis("off")
    fig.suptitle("Formation slots in the leader's frame (forward up, left to the left), spacing d = 1 m; "
                 "L = leader, 1.. = followers in scenario order", fontsize=11)
    fig.supxlabel("right [m]", fontsize=10)
    fig.supylabel("forward [m]", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return len(items)


def main(argv: list[str] | None = None) -> int:
    """Draw docs/formations.png (or -o FILE)."""
    p = argparse.ArgumentParser(prog="python -m replay.formations_figure", description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", default=str(OUT), metavar="FILE", help="image to write (default: %(default)s)")
    a = p.parse_args(argv)
    try:
        n = draw(Path(a.output))
    except OSError as exc:
        print(f"formations_figure: error: {a.output}: cannot write: {exc.strerror}", file=sys.stderr)
        return 1
    print(f"wrote {a.output}: {n} panels")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
