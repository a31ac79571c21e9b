"""results.csv, report.md (per suite and variant, confidence intervals, paired comparison), figures.

Success rates carry a Wilson 95 % interval; two variants on the same worlds are compared run by
run (wins = worlds only the first succeeds on, losses = only the second), with an exact two-sided
McNemar test (binomial on the discordant pairs).

Rows of scenario files (``fleet eval PATH``) add the columns FILE_COLUMNS (``sim_s``, ``file``,
``error``); a file that did not load is one row with variant "" and its ``error``, counted as a
failure of every variant of its suite (the rates, the gates) and listed in the report.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Sequence
from pathlib import Path

from scipy.stats import binomtest

COLUMNS = ("suite", "variant", "seed", "world", "kind", "robots", "name", "passage_m", "carved_m", "density_ppm2",
           "success", "goal_settled", "leader_arrived", "end_reason", "collisions", "time_to_goal_s",
           "leader_arrival_s", "goal_distance_m", "path_ratio", "formation_rms_m", "formation_rms_run_m",
           "min_clearance_m", "stall_recoveries", "escape_episodes", "trail_episodes", "turn_saturation",
           "max_final_slot_error_m", "far_followers", "wall_s", "goal_reached", "goal_reached_true",
           "true_goal_distance_m", "true_formation_rms_m", "true_formation_rms_run_m", "true_min_clearance_m",
           "odometry_error_max_m", "contacts")
"""``contacts``: every contact episode of the run as it began, ``; ``-separated: time, robot, its role and
behaviour then, and what it touched (the nearest obstacle or robot, and its gap [m]).
``goal_reached``: the leader within its goal tolerance at the end, as believed. The ``true_*`` columns
are the run's truth (summary.json's ``truth`` block) when its odometry errs, and equal the believed
ones when it does not (then ``odometry_error_max_m`` is 0)."""

FILE_COLUMNS = ("sim_s", "file", "error")
"""Added after COLUMNS when a row is a scenario file's (a suite-only results.csv has COLUMNS alone)."""

Row = dict[str, object]


def columns(rows: Sequence[Row]) -> tuple[str, ...]:
    """The columns of results.csv for ``rows``."""
    return COLUMNS + FILE_COLUMNS if any("error" in r for r in rows) else COLUMNS


def write_csv(rows: Sequence[Row], path: Path) -> None:
    cols = columns(rows)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in cols})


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


def _min(xs: list[float]) -> float:
    xs = [x for x in xs if not math.isnan(x)]
    return min(xs) if xs else math.nan


def rate(rows: Sequence[Row], key: str = "success") -> str:
    k, n = sum(bool(r[key]) for r in rows), len(rows)
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]" if n else "-"


def groups(rows: Sequence[Row], *keys: str) -> dict[tuple, list[Row]]:
    out: dict[tuple, list[Row]] = {}
    for r in rows:
        out.setdefault(tuple(r[k] for k in keys), []).append(r)
    return out


def not_loaded(r: Row) -> bool:
    """A scenario file that did not load (one row, no variant)."""
    return r["variant"] == "" and bool(r.get("error"))


def by_variant(rows: Sequence[Row], names: Sequence[str] = ()) -> dict[tuple, list[Row]]:
    """Rows by (suite, variant); a file that did not load counts in every variant of the evaluation (``names``,
    or those the rows have)."""
    variants = list(names) or sorted({str(r["variant"]) for r in rows if not not_loaded(r)})
    out: dict[tuple, list[Row]] = {}
    for r in rows:
        for v in variants if not_loaded(r) else [r["variant"]]:
            out.setdefault((r["suite"], v), []).append(r)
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
        f"{rms_run:.3f} / {rms_end:.3f}", f"{_min([float(r['min_clearance_m']) for r in rs]):.3f}",
        f"{_mean([r['stall_recoveries'] for r in rs]):.2f}", f"{_mean([r['escape_episodes'] for r in rs]):.2f}",
        f"{100 * _mean([r['turn_saturation'] for r in rs]):.1f}", str(far),
    ]
    return "| " + " | ".join(cells) + " |"


RULE_HEAD = {"goal+formation": "success (all robots, 0 contacts)", "goal": "success (leader at goal, 0 contacts)"}
HEAD = ("| variant | success (all robots, 0 contacts) [95 % CI] | leader reached goal | runs with contact (contacts) "
        "| median time [s] | median path / shortest | median RMS run / last 10 s [m] | min clearance [m] "
        "| stall recoveries / run | escapes / run | turn saturated [%] | runs with a follower > 2 m off |")


def _suite(suite: str, rows: list[Row], variants: list[str], success: str = "goal+formation") -> list[str]:
    head = HEAD.replace(RULE_HEAD["goal+formation"], RULE_HEAD[success])
    lost = [r for r in rows if not_loaded(r)]
    rs = [r for r in rows if not not_loaded(r)]
    if not rs:  # no file of this PATH loaded
        return [f"## Suite `{suite}`", *_errors(rows), ""]
    lines = [f"## Suite `{suite}`", "", head, "|---" * 12 + "|"]
    lines += [_variant_line(v, [r for r in rs if r["variant"] == v] + lost) for v in variants
              if lost or any(r["variant"] == v for r in rs)]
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
    return lines + _truth(rs, variants) + _failures(rs) + _contacts(rs) + _errors(rows) + [""]


def _truth(rs: list[Row], variants: list[str]) -> list[str]:
    """Belief against truth per variant, when some run's odometry erred (``[odometry]``)."""
    if not any(float(r.get("odometry_error_max_m") or 0.0) > 0.0 for r in rs):
        return []
    lines = ["", "Believed against true (the robots' odometry errs in some runs; the true figures are the world's):",
             "", "| variant | goal reached, believed | goal reached, in truth | median RMS run, believed / true [m] "
             "| median RMS last 10 s, believed / true [m] | min clearance, believed / true [m] | contacts "
             "| worst odometry error [m] |", "|---" * 8 + "|"]
    for v in variants:
        vr = [r for r in rs if r["variant"] == v]
        if not vr:
            continue
        team = [r for r in vr if int(r["robots"]) > 1]
        cells = [v, f"{sum(bool(r['goal_reached']) for r in vr)}/{len(vr)}",
                 f"{sum(bool(r['goal_reached_true']) for r in vr)}/{len(vr)}",
                 f"{_median([r['formation_rms_run_m'] for r in team]):.3f} / "
                 f"{_median([r['true_formation_rms_run_m'] for r in team]):.3f}",
                 f"{_median([r['formation_rms_m'] for r in team]):.3f} / "
                 f"{_median([r['true_formation_rms_m'] for r in team]):.3f}",
                 f"{_min([float(r['min_clearance_m']) for r in vr]):.3f} / "
                 f"{_min([float(r['true_min_clearance_m']) for r in vr]):.3f}",
                 str(sum(int(r["collisions"]) for r in vr)),
                 f"{max(float(r['odometry_error_max_m']) for r in vr):.3f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _errors(rows: list[Row]) -> list[str]:
    bad = [r for r in rows if r.get("error")]
    if not bad:
        return []
    lines = ["", f"Worlds that did not run ({len(bad)}, counted as failures):", ""]
    return lines + [f"- `{r['world']}` ({'variant ' + str(r['variant']) if r['variant'] else 'did not load'}): "
                    f"{r['error']}" for r in bad]


def _contacts(rs: list[Row]) -> list[str]:
    """Every contact of the suite with its cause, and the counts by behaviour and by what was touched."""
    every = [(r, c) for r in rs for c in str(r.get("contacts") or "").split("; ") if c]
    if not every:
        return []
    by_doing: dict[str, int] = {}
    by_what: dict[str, int] = {}
    for _, c in every:
        doing = c.split("(", 1)[1].split(")", 1)[0] if "(" in c else "?"
        what = c.split(") ", 1)[1].split(" ", 1)[0] if ") " in c else "?"
        by_doing[doing] = by_doing.get(doing, 0) + 1
        by_what[what] = by_what.get(what, 0) + 1
    lines = ["", f"Contacts ({len(every)} in {len({id(r) for r, _ in every})} runs), by behaviour: "
             + ", ".join(f"{k} {v}" for k, v in sorted(by_doing.items(), key=lambda kv: (-kv[1], kv[0])))
             + "; by what was touched: "
             + ", ".join(f"{k} {v}" for k, v in sorted(by_what.items(), key=lambda kv: (-kv[1], kv[0]))), ""]
    lines += [f"- {r['variant']} {r['name']}: {c}" for r, c in every[:60]]
    if len(every) > 60:
        lines.append(f"- ... and {len(every) - 60} more (results.csv, column contacts)")
    return lines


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


def report_md(rows: Sequence[Row], title: str, wall_s: float, jobs: int, success: str = "goal+formation",
              time_limit_s: float = 0.0) -> str:
    lines = [f"# {title}", "", f"{len(rows)} runs in {wall_s:.0f} s with {jobs} workers "
             f"({60 * len(rows) / max(wall_s, 1e-9):.0f} runs per minute).", ""]
    if success != "goal+formation" or time_limit_s > 0:
        rule = ("every squad's leader reached its goal" if success == "goal" else
                "the goal reached and settled, every follower in its slot")
        limit = f"; every world limited to {time_limit_s:g} s of sim time" if time_limit_s > 0 else ""
        lines += [f"Success (`--success {success}`): {rule}, with 0 contacts{limit}.", ""]
    variants = sorted({str(r["variant"]) for r in rows if not not_loaded(r)}, key=lambda v: (v != "default", v))
    for (suite,), rs in sorted(groups(rows, "suite").items()):
        lines += _suite(suite, rs, variants, success)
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
        if ax.get_legend_handles_labels()[0]:  # a scenario file has no density: nothing to label
            ax.legend()
    for v in variants:
        t = [float(r["time_to_goal_s"]) for r in rows if r["variant"] == v and r["success"]]
        if t:
            axes[2].hist(t, bins=20, alpha=0.5, label=v)
    axes[2].set_xlabel("time to goal [s] (successful runs)")
    if axes[2].get_legend_handles_labels()[0]:
        axes[2].legend()
    fig.tight_layout()
    p = out / "success.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    paths.append(p)
    return paths


def compare(a: Sequence[Row], b: Sequence[Row]) -> str:
    """What changed between two evaluations: rates per suite and variant, and the runs that flipped."""
    ga, gb = by_variant(a), by_variant(b)
    lines = []
    for suite, variant in sorted(set(ga) | set(gb)):
        ra, rb = ga.get((suite, variant), []), gb.get((suite, variant), [])
        wa, wb = {r["world"]: r for r in ra}, {r["world"]: r for r in rb}
        lines.append(f"{suite} / {variant}: {rate(list(wa.values())) if ra else '-'}  ->  "
                     f"{rate(list(wb.values())) if rb else '-'}")
        common = sorted(set(wa) & set(wb))
        gained = [w for w in common if wb[w]["success"] and not wa[w]["success"]]
        lost = [w for w in common if wa[w]["success"] and not wb[w]["success"]]
        if gained:
            lines.append(f"  now succeed ({len(gained)}): worlds {', '.join(map(str, gained[:40]))}")
        if lost:
            lines.append(f"  now fail ({len(lost)}): worlds {', '.join(map(str, lost[:40]))}")
    return "\n".join(lines)


def _value_key(v: str) -> tuple[int, float, str]:
    """Swept values in numeric order where they are numbers, else as text."""
    try:
        return 0, float(v), v
    except ValueError:
        return 1, 0.0, v


def sweep_md(rows: Sequence[Row], points: dict[str, dict[str, str]], out: Path) -> str:
    """The sweep's section of report.md: per swept parameter, success and RMS against its value
    (each value's runs pooled over the other parameters), and ``sweep_<parameter>.png``.

    ``points``: variant name -> {parameter: value} of the grid point it runs.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(dict.fromkeys(k for p in points.values() for k in p))
    lines = ["## Sweep", "", f"{len(points)} grid points over {', '.join(f'`{k}`' for k in keys)}; each value's runs "
             "pooled over the other parameters' values.", ""]
    for key in keys:
        values = sorted({p[key] for p in points.values()}, key=_value_key)
        lines += [f"### `{key}`", "", "| value | runs | success | median RMS last 10 s [m] | median time to goal [s] |",
                  "|---|---|---|---|---|"]
        xs, ps, los, his, rms = [], [], [], [], []
        for v in values:
            names = {n for n, p in points.items() if p[key] == v}
            rs = [r for r in rows if r["variant"] in names and not not_loaded(r)]
            k = sum(bool(r["success"]) for r in rs)
            med = _median([float(r["formation_rms_m"]) for r in rs])  # type: ignore[arg-type]
            t = _median([float(r["time_to_goal_s"]) for r in rs if r["success"]])  # type: ignore[arg-type]
            lines.append(f"| {v} | {len(rs)} | {rate(rs)} | {med:.3f} | {t:.1f} |")
            if rs:
                lo, hi = wilson(k, len(rs))
                xs.append(v)
                ps.append(k / len(rs))
                los.append(max(0.0, k / len(rs) - lo))
                his.append(max(0.0, hi - k / len(rs)))
                rms.append(med)
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.5))
        pos = list(range(len(xs)))
        a1.errorbar(pos, ps, yerr=[los, his], marker="o", capsize=3)
        a1.set_ylabel("success")
        a1.set_ylim(-0.05, 1.05)
        a2.plot(pos, rms, marker="o")
        a2.set_ylabel("median formation RMS, last 10 s [m]")
        for ax in (a1, a2):
            ax.set_xticks(pos, xs)
            ax.set_xlabel(key)
        fig.tight_layout()
        name = f"sweep_{re.sub(r'[^A-Za-z0-9_.-]+', '_', key)}.png"
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
        lines += ["", f"![success and RMS against {key}]({name})", ""]
    return "\n".join(lines)
