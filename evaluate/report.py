"""results.csv, report.md (per suite and variant, confidence intervals, paired comparison), figures.

Success rates carry a Wilson 95 % interval; two variants on the same worlds are compared run by
run (wins = worlds only the first succeeds on, losses = only the second), with an exact two-sided
McNemar test (binomial on the discordant pairs).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

from scipy.stats import binomtest

COLUMNS = ("suite", "variant", "seed", "world", "kind", "robots", "name", "passage_m", "carved_m", "density_ppm2",
           "success", "goal_settled", "leader_arrived", "end_reason", "collisions", "time_to_goal_s",
           "leader_arrival_s", "goal_distance_m", "path_ratio", "formation_rms_m", "formation_rms_run_m",
           "min_clearance_m", "stall_recoveries", "escape_episodes", "trail_episodes", "turn_saturation",
           "max_final_slot_error_m", "far_followers", "wall_s")

Row = dict[str, object]


def write_csv(rows: Sequence[Row], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in COLUMNS})


def _typed(v: str) -> object:
    if v in ("True", "False"):
        return v == "True"
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


def read_csv(path: Path) -> list[Row]:
    with open(path, newline="") as f:
        return [{k: _typed(v) for k, v in r.items()} for r in csv.DictReader(f)]


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of k successes in n."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def _median(xs: list[float]) -> float:
    xs = sorted(x for x in xs if isinstance(x, (int, float)) and math.isfinite(x))
    if not xs:
        return math.nan
    m = len(xs) // 2
    return xs[m] if len(xs) % 2 else 0.5 * (xs[m - 1] + xs[m])


def _mean(xs: list[float]) -> float:
    xs = [x for x in xs if isinstance(x, (int, float)) and math.isfinite(x)]
    return math.fsum(xs) / len(xs) if xs else math.nan


def rate(rows: Sequence[Row], key: str = "success") -> str:
    k, n = sum(bool(r[key]) for r in rows), len(rows)
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]" if n else "-"


def groups(rows: Sequence[Row], *keys: str) -> dict[tuple, list[Row]]:
    out: dict[tuple, list[Row]] = {}
    for r in rows:
        out.setdefault(tuple(r[k] for k in keys), []).append(r)
    return out


def paired(rows: Sequence[Row], a: str, b: str) -> tuple[int, int, int, float]:
    """(worlds, wins of a, losses of a, McNemar p) over the worlds both variants ran."""
    by = groups(rows, "suite", "world", "variant")
    worlds = {(s, w) for s, w, _ in by}
    wins = losses = n = 0
    for s, w in sorted(worlds):
        ra, rb = by.get((s, w, a)), by.get((s, w, b))
        if not ra or not rb:
            continue
        n += 1
        sa, sb = bool(ra[0]["success"]), bool(rb[0]["success"])
        wins += sa and not sb
        losses += sb and not sa
    p = binomtest(wins, wins + losses, 0.5).pvalue if wins + losses else 1.0
    return n, wins, losses, p


PASSAGE_BINS = ((0.0, 0.40), (0.40, 0.50), (0.50, 0.60), (0.60, 1.0), (1.0, 9.9))


def _bin_table(rows: Sequence[Row], key: str, bins: Sequence[tuple[float, float]], unit: str) -> list[str]:
    out = [f"| {key} [{unit}] | " + " | ".join(sorted({str(r['variant']) for r in rows})) + " |",
           "|---|" + "---|" * len({r["variant"] for r in rows})]
    for lo, hi in bins:
        sel = [r for r in rows if lo <= float(r[key]) < hi]  # type: ignore[arg-type]
        if not sel:
            continue
        cells = [rate([r for r in sel if r["variant"] == v]) for v in sorted({str(r["variant"]) for r in rows})]
        out.append(f"| {lo:.2f}-{hi:.2f} | " + " | ".join(cells) + " |")
    return out


def _variant_line(v: str, rs: list[Row]) -> str:
    contacts = sum(int(r["collisions"]) for r in rs)
    contact_runs = sum(int(r["collisions"]) > 0 for r in rs)
    far = sum(bool(r["far_followers"]) for r in rs)
    team = [r for r in rs if int(r["robots"]) > 1]  # formation RMS: runs with followers only
    rms_run, rms_end = _median([r["formation_rms_run_m"] for r in team]), _median([r["formation_rms_m"] for r in team])
    cells = [
        v, rate(rs), rate(rs, "leader_arrived"), f"{contact_runs} ({contacts})",
        f"{_median([r['time_to_goal_s'] for r in rs]):.1f}", f"{_median([r['path_ratio'] for r in rs]):.2f}",
        f"{rms_run:.3f} / {rms_end:.3f}", f"{min(float(r['min_clearance_m']) for r in rs):.3f}",
        f"{_mean([r['stall_recoveries'] for r in rs]):.2f}", f"{_mean([r['escape_episodes'] for r in rs]):.2f}",
        f"{100 * _mean([r['turn_saturation'] for r in rs]):.1f}", str(far),
    ]
    return "| " + " | ".join(cells) + " |"


HEAD = ("| variant | success (all robots, 0 contacts) [95 % CI] | leader reached goal | runs with contact (contacts) "
        "| median time [s] | median path / shortest | median RMS run / last 10 s [m] | min clearance [m] "
        "| stall recoveries / run | escapes / run | turn saturated [%] | runs with a follower > 2 m off |")


def _suite(suite: str, rs: list[Row], variants: list[str]) -> list[str]:
    lines = [f"## Suite `{suite}`", "", HEAD, "|---" * 12 + "|"]
    lines += [_variant_line(v, [r for r in rs if r["variant"] == v]) for v in variants
              if any(r["variant"] == v for r in rs)]
    lines += ["", "By robots:", "", "| robots | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
    for (n,), nr in sorted(groups(rs, "robots").items()):
        lines.append(f"| {n} | " + " | ".join(rate([r for r in nr if r["variant"] == v]) for v in variants) + " |")
    lines += ["", "By passage radius (bottleneck of the world, grid search):", ""]
    lines += _bin_table(rs, "passage_m", PASSAGE_BINS, "m")
    if len(variants) > 1:
        lines += ["", "Paired on the same worlds:", "", "| A vs B | worlds | A only | B only | McNemar p |",
                  "|---|---|---|---|---|"]
        for b in variants[1:]:
            n, wi, lo, p = paired(rs, variants[0], b)
            sig = "significant" if p < 0.05 else "not significant"
            lines.append(f"| {variants[0]} vs {b} | {n} | {wi} | {lo} | {p:.2g} ({sig}) |")
    return lines + _failures(rs) + [""]


def _failures(rs: list[Row]) -> list[str]:
    fails = [r for r in rs if not r["success"]]
    if not fails:
        return []
    lines = ["", "Failures by end reason and variant:", ""]
    for (v, why), fr in sorted(groups(fails, "variant", "end_reason").items()):
        contact = sum(int(r["collisions"]) > 0 for r in fr)
        lines.append(f"- {v}: {why}: {len(fr)} (with contact: {contact}; leader reached the goal: "
                     f"{sum(bool(r['leader_arrived']) for r in fr)})")
    far = [r for r in rs if r["far_followers"]]
    if far:
        lines += ["", "Followers that ended more than 2 m from their slot (robot:error:last behaviour):", ""]
        lines += [f"- {r['variant']} {r['name']}: {r['far_followers']}" for r in far[:30]]
    return lines


def report_md(rows: Sequence[Row], title: str, wall_s: float, jobs: int) -> str:
    lines = [f"# {title}", "", f"{len(rows)} runs in {wall_s:.0f} s with {jobs} workers "
             f"({60 * len(rows) / max(wall_s, 1e-9):.0f} runs per minute).", ""]
    variants = sorted({str(r["variant"]) for r in rows}, key=lambda v: (v != "default", v))
    for (suite,), rs in sorted(groups(rows, "suite").items()):
        lines += _suite(suite, rs, variants)
    return "\n".join(lines)


def figures(rows: Sequence[Row], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    variants = sorted({str(r["variant"]) for r in rows}, key=lambda v: (v != "default", v))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for key, ax, bins in (("passage_m", axes[0], PASSAGE_BINS),
                          ("density_ppm2", axes[1], ((0, 0.2), (0.2, 0.4), (0.4, 1.0), (1.0, 2.5), (2.5, 3.0),
                                                     (3.0, 3.5), (3.5, 9.0)))):
        for v in variants:
            xs, ys, es = [], [], []
            for lo, hi in bins:
                sel = [r for r in rows if r["variant"] == v and lo <= float(r[key]) < hi]  # type: ignore[arg-type]
                if sel:
                    k = sum(bool(r["success"]) for r in sel)
                    a, b = wilson(k, len(sel))
                    p = k / len(sel)
                    xs.append(0.5 * (lo + min(hi, 3.0 if key == "passage_m" else 5.0)))
                    ys.append(p)
                    es.append((max(0.0, p - a), max(0.0, b - p)))
            if xs:
                ax.errorbar(xs, ys, yerr=list(zip(*es, strict=True)), marker="o", capsize=3, label=v)
        ax.set_xlabel("passage radius [m]" if key == "passage_m" else "obstacle density [1/m^2]")
        ax.set_ylabel("success")
        ax.set_ylim(-0.05, 1.05)
        ax.legend()
    for v in variants:
        t = [float(r["time_to_goal_s"]) for r in rows if r["variant"] == v and r["success"]]
        if t:
            axes[2].hist(t, bins=20, alpha=0.5, label=v)
    axes[2].set_xlabel("time to goal [s] (successful runs)")
    axes[2].legend()
    fig.tight_layout()
    p = out / "success.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths.append(p)
    return paths


def compare(a: Sequence[Row], b: Sequence[Row]) -> str:
    """What changed between two evaluations: rates per suite and variant, and the runs that flipped."""
    ka = {(r["suite"], r["variant"], r["world"]): r for r in a}
    kb = {(r["suite"], r["variant"], r["world"]): r for r in b}
    lines = []
    for (suite, variant), _ in sorted(groups(list(a) + list(b), "suite", "variant").items()):
        ra = [r for k, r in ka.items() if k[:2] == (suite, variant)]
        rb = [r for k, r in kb.items() if k[:2] == (suite, variant)]
        lines.append(f"{suite} / {variant}: {rate(ra) if ra else '-'}  ->  {rate(rb) if rb else '-'}")
        common = sorted({k for k in ka if k[:2] == (suite, variant)} & set(kb))
        gained = [k[2] for k in common if kb[k]["success"] and not ka[k]["success"]]
        lost = [k[2] for k in common if ka[k]["success"] and not kb[k]["success"]]
        if gained:
            lines.append(f"  now succeed ({len(gained)}): worlds {', '.join(map(str, gained[:40]))}")
        if lost:
            lines.append(f"  now fail ({len(lost)}): worlds {', '.join(map(str, lost[:40]))}")
    return "\n".join(lines)
