"""``fleet eval SUITE|PATH ... --out DIR`` and ``fleet eval --compare A B``."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from schemas.errors import EXIT_ERROR, EXIT_FAILED, FleetError

MAX_TIME_LIMIT_S = 1e5
"""The largest --time-limit (a scenario's duration_s range)."""


def _time_limit(text: str) -> float:
    """argparse type: a duration in (0, 1e5] s."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(x) and 0.0 < x <= MAX_TIME_LIMIT_S):
        raise argparse.ArgumentTypeError(f"must be a number > 0 and <= {MAX_TIME_LIMIT_S:g}, not {text}")
    return x


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from evaluate.runner import RULES
    from evaluate.suites import SUITES, VARIANTS

    p = sub.add_parser("eval", help="run seeded suites of generated worlds, or your own scenario files, in process "
                                    "and report",
                       description="Run every world of each SUITE (or each scenario file a PATH names) under each "
                                   "variant (in process, in parallel) and write results.csv, report.md, figures and, "
                                   "for every failed run, its scenario file and MCAP under DIR/failures/. Exit 3 "
                                   "when a --gate threshold is missed.")
    p.add_argument("suites", nargs="*", metavar="SUITE_OR_PATH",
                   help=f"suites: {', '.join(SUITES)}; anything else is a PATH: a scenario file, a directory (its "
                        "*.toml) or a quoted glob (expanded by fleet eval; ** recurses), each file a world named by "
                        "its path relative to the directory or the glob's base (docs/WORLDS.md)")
    p.add_argument("--worlds", type=int, default=None, help="worlds per suite (default: 300 dense, 20 ci, else 100)")
    p.add_argument("--seed", type=int, default=2, help="suite seed (default: %(default)s; tuning used seed 1)")
    p.add_argument("--variant", action="append", default=[], metavar="NAME[=KEY=VALUE,...]",
                   help=f"a variant: built in {', '.join(VARIANTS)}, or NAME=KEY=VALUE,... (repeatable; "
                        "default: default and paper)")
    p.add_argument("--success", choices=RULES, default=RULES[0],
                   help="what a successful run is: goal+formation (the goal reached and settled, every follower "
                        "in its slot, 0 contacts) or goal (the leader reached its goal, 0 contacts) "
                        "(default: %(default)s)")
    p.add_argument("--time-limit", type=_time_limit, default=0.0, metavar="S",
                   help="end every run after S s of sim time (overrides each world's duration_s)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default: %(default)s)")
    p.add_argument("--out", default="", metavar="DIR", help="output directory")
    p.add_argument("--no-artifacts", action="store_true", help="do not write failed runs' scenario files and MCAPs")
    p.add_argument("--gate", action="append", default=[], metavar="SUITE/VARIANT>=RATE",
                   help="fail (exit 3) when a suite's variant succeeds in fewer than RATE of its worlds (a PATH "
                        "suite as given: worlds/*.toml/default>=0.9)")
    p.add_argument("--compare", nargs=2, metavar=("A", "B"), help="print what changed between two evaluations")
    p.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="sweep a parameter (repeatable: the grid of every combination, each point a variant; with "
                        "--variant, the grid under each); report.md gains success and RMS against each swept value")
    p.add_argument("--seeds", type=_seeds, default=None, metavar="A..B",
                   help="several suite seeds (A..B inclusive, or A,B,C): each suite's worlds under each seed")
    p.add_argument("--cluster", default="", metavar="ADDRESS",
                   help="run every world as a task on a Dask cluster: tcp://HOST:PORT of its scheduler, or auto "
                        "($DASK_SCHEDULER_ADDRESS); results and failed runs' files come back to --out (needs "
                        "pip install -e '.[cluster]'; docs/EVAL.md)")
    p.set_defaults(func=cmd_eval)


def _seeds(text: str) -> tuple[int, ...]:
    """argparse type: ``A..B`` (inclusive) or ``A,B,C`` -> the seeds."""
    try:
        if ".." in text:
            a, _, b = text.partition("..")
            lo, hi = int(a), int(b)
            if hi < lo or hi - lo >= 10_000:
                raise ValueError
            return tuple(range(lo, hi + 1))
        out = tuple(int(x) for x in text.split(",") if x.strip())
        if not out:
            raise ValueError
        return out
    except ValueError:
        raise argparse.ArgumentTypeError(f"not A..B (A <= B, at most 10000 seeds) or A,B,C: {text!r}") from None


def sweep_grid(sweeps: list[str], bases: list[tuple[str, tuple[str, ...]]],
               ) -> tuple[list[tuple[str, tuple[str, ...]]], dict[str, dict[str, str]]]:
    """The variants of ``--sweep KEY=V1,V2,...`` (every combination, under each base variant) and
    each one's grid point (variant name -> {key: value}).

    A point's name is its ``key=value`` pairs, each key by its last part unless two keys share it;
    under a base other than the default alone it is ``base:point``.

    Raises:
        ValueError: a sweep that is not KEY=V1,V2,..., or a key swept twice.
    """
    import itertools

    axes: list[tuple[str, list[str]]] = []
    for sw in sweeps:
        key, sep, rest = sw.partition("=")
        values = [v.strip() for v in rest.split(",") if v.strip()]
        if not sep or not key.strip() or not values:
            raise ValueError(f"--sweep {sw!r}: give KEY=V1,V2,... (e.g. follower.k1_ps=0.5,1,2)")
        if key.strip() in (k for k, _ in axes):
            raise ValueError(f"--sweep: {key.strip()} swept twice")
        axes.append((key.strip(), list(dict.fromkeys(values))))
    lasts = [k.rpartition(".")[2] for k, _ in axes]
    short = [last if lasts.count(last) == 1 else k for (k, _), last in zip(axes, lasts, strict=True)]
    variants: list[tuple[str, tuple[str, ...]]] = []
    points: dict[str, dict[str, str]] = {}
    alone = len(bases) == 1 and bases[0][0] == "default"
    for bname, bsets in bases:
        for combo in itertools.product(*(vs for _, vs in axes)):
            point = ",".join(f"{s}={v}" for s, v in zip(short, combo, strict=True))
            name = point if alone else f"{bname}:{point}"
            variants.append((name, (*bsets, *(f"{k}={v}" for (k, _), v in zip(axes, combo, strict=True)))))
            points[name] = {k: v for (k, _), v in zip(axes, combo, strict=True)}
    return variants, points


def _gates(rows: list[dict[str, object]], gates: list[str], names: tuple[str, ...] = ()) -> list[str]:
    from evaluate.report import by_variant

    groups = by_variant(rows, names)
    suites = {r["suite"] for r in rows}
    bad = []
    for g in gates:
        key, _, thr = g.partition(">=")
        suite, _, variant = (key, "", "") if key in suites else key.rpartition("/")
        rs = groups.get((suite, variant or "default"), [])
        k = sum(bool(r["success"]) for r in rs)
        if not rs or k / len(rs) < float(thr):
            bad.append(f"{g}: {k}/{len(rs)}")
    return bad


def _check_variants(scn: object, variants: list[tuple[str, tuple[str, ...]]]) -> None:
    """Apply each variant to a world of the evaluation and check the controllers it names.

    Raises:
        FleetError: a bad key or value, or a controller that cannot be found or configured.
    """
    from pioneer_fleet.registry import check_scenario
    from replay.spec import apply_sets

    for name, sets in variants:
        try:
            check_scenario(apply_sets(scn, sets), source=f"variant {name}")  # type: ignore[arg-type]
        except FleetError as exc:
            raise FleetError(f"variant {name}: {exc}" if not str(exc).startswith("variant") else str(exc)) from None


def _tasks(a: argparse.Namespace, variants: list[tuple[str, tuple[str, ...]]], files: list, out: Path) -> list:
    """One task per (world, variant), suites and PATHs in argument order; the rows of files that did not load."""
    from evaluate.runner import Task, error_row
    from evaluate.suites import DEFAULT_WORLDS, SUITES

    common = {"out": str(out), "artifacts": not a.no_artifacts, "success": a.success, "time_limit_s": a.time_limit}
    seeds = a.seeds or (a.seed,)
    by_arg: dict[str, list] = {}
    for wf in files:
        by_arg.setdefault(wf.suite, []).append(wf)
    items: list = []
    for s in a.suites:
        if s in SUITES:
            items += [Task(suite=s, seed=seed, index=i, variant=name, sets=sets, **common) for seed in seeds
                      for i in range(a.worlds or DEFAULT_WORLDS.get(s, 100)) for name, sets in variants]
            continue
        for wf in by_arg.pop(s, []):  # a PATH given twice runs once
            if wf.error:
                items.append(error_row(wf.suite, wf.world, "", wf.file, wf.error))
                continue
            items += [Task(suite=s, seed=0, index=0, variant=name, sets=sets, file=wf.file, world_id=wf.world,
                           text=wf.text, **common) for name, sets in variants]
    return items


def _run(items: list, jobs: int, cluster: str = "", out: Path | None = None) -> tuple[list[dict[str, object]], object]:
    """Rows in item order: each task run (in parallel, or on the cluster), each ready row (a file that
    did not load) as it is; and the cluster's stats (None locally). After Ctrl-C, the rows of the
    runs that finished (the stats say ``interrupted``; locally, the rows before the first unfinished)."""
    from evaluate.runner import Task, run_tasks

    tasks = [t for t in items if isinstance(t, Task)]
    if cluster:
        from tqdm import tqdm

        from evaluate.cluster import run_tasks_cluster

        with tqdm(total=len(tasks), unit="run", dynamic_ncols=True, leave=True) as bar:
            def progress(done: int, running: int, retried: int) -> None:
                bar.n = done
                bar.set_postfix_str(f"on workers {running}, retried {retried}", refresh=False)
                bar.refresh()

            rows, stats = run_tasks_cluster(tasks, cluster, out or Path("."), progress)
        it = iter(rows)
        return [r for r in (next(it) if isinstance(t, Task) else t for t in items) if r is not None], stats
    done = iter(run_tasks(tasks, jobs, progress=True))
    got: list[dict[str, object]] = []
    try:
        for t in items:
            got.append(next(done) if isinstance(t, Task) else t)
    except KeyboardInterrupt:
        return got, "interrupted"
    return got, None


def _first_world(suites: list[str], files: list, seed: int) -> object | None:
    """The world the variants are checked on: the first suite's first, or the first file that loads."""
    from evaluate.paths import scenario_of
    from evaluate.suites import SUITES, world_of

    for s in suites:
        if s in SUITES:
            return world_of(s, seed, 0).scenario
        wf = next((w for w in files if w.suite == s and not w.error), None)
        if wf is not None:
            return scenario_of(wf)
    return None


def _prepare(a: argparse.Namespace) -> tuple[list, list[tuple[str, tuple[str, ...]]], dict[str, dict[str, str]]]:
    """The PATHs' files, read; the variants (with ``--sweep``'s grid), checked; each grid point.

    Raises:
        FleetError: a PATH that matches nothing (message for exit 2), a bad variant or --sweep (_Usage,
            exit 2), a variant or swept value a world does not take (exit 1, "variant ...").
    """
    from evaluate.paths import resolve
    from evaluate.suites import SUITES, parse_variant

    files = resolve([s for s in dict.fromkeys(a.suites) if s not in SUITES])
    points: dict[str, dict[str, str]] = {}
    try:
        variants = [parse_variant(v) for v in (a.variant or ["default", "paper"])]
        if a.sweep:
            variants, points = sweep_grid(a.sweep, variants if a.variant else [("default", ())])
    except ValueError as exc:
        raise _Usage(str(exc)) from None
    scn = _first_world(a.suites, files, a.seed)
    if scn is not None:  # every variant's controllers and parameters, before any run: one clear line
        _check_variants(scn, variants)
    return files, variants, points


class _Usage(FleetError):
    """A command-line mistake (exit 2)."""


def _cluster_address(a: argparse.Namespace) -> str:
    """The scheduler's address of ``--cluster`` ("" without it).

    Raises:
        _Usage: --cluster auto without its variable.
    """
    if not a.cluster:
        return ""
    from evaluate.cluster import resolve_address

    try:
        return resolve_address(a.cluster)
    except FleetError as exc:
        raise _Usage(str(exc)) from None


def cmd_eval(a: argparse.Namespace) -> int:
    from evaluate import report
    from evaluate.paths import NoWorlds
    from evaluate.suites import SUITES

    if a.compare:
        ra, rb = (report.read_csv(Path(d) / "results.csv" if Path(d).is_dir() else Path(d)) for d in a.compare)
        print(report.compare(ra, rb))
        return 0
    if not a.suites or not a.out:
        print("fleet eval: error: give SUITE or PATH ... and --out DIR (or --compare A B)", file=sys.stderr)
        return 2
    try:
        files, variants, points = _prepare(a)
        cluster = _cluster_address(a)
    except NoWorlds as exc:
        print(f"fleet eval: error: {exc} (suites: {', '.join(SUITES)}; a PATH is a scenario file, a directory "
              "with *.toml files or a glob that matches some)", file=sys.stderr)
        return 2
    except _Usage as exc:
        print(f"fleet eval: error: {exc}", file=sys.stderr)
        return 2
    except FleetError as exc:
        print(f"fleet eval: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    items = _tasks(a, variants, files, out)
    t0 = time.perf_counter()
    try:
        rows, stats = _run(items, a.jobs, cluster, out)
    except FleetError as exc:  # the cluster: not reached, no workers, other code
        print(f"fleet eval: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except Exception as exc:  # a bad --variant key shows up in the first run
        print(f"fleet eval: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    wall = time.perf_counter() - t0
    interrupted = stats == "interrupted" or bool(getattr(stats, "interrupted", False))
    _write(a, rows, variants, files, out, wall, stats if cluster else None, points)
    if interrupted:
        print(f"fleet eval: interrupted: wrote the {len(rows)} of {len(items)} runs that finished -> {out}",
              file=sys.stderr)
        return 130
    return _summary(a, rows, wall, out, tuple(name for name, _ in variants))


def _write(a: argparse.Namespace, rows: list[dict[str, object]], variants: list, files: list, out: Path,
           wall: float, stats: object = None, points: dict[str, dict[str, str]] | None = None) -> None:
    import msgspec

    from evaluate import report

    report.write_csv(rows, out / "results.csv")
    first = (a.seeds or (a.seed,))[0]
    seeds = f"seeds {a.seeds[0]}..{a.seeds[-1]}" if a.seeds and len(a.seeds) > 1 else f"seed {first}"
    title = f"fleet eval {' '.join(a.suites)} ({seeds})"
    text = report.report_md(rows, title, wall, a.jobs, a.success, a.time_limit)
    if stats is not None:
        n = len(getattr(stats, "tasks_by_worker", {}))
        text = text.replace(f"with {a.jobs} workers", f"on a Dask cluster ({n} workers ran tasks)", 1)
    if points and rows:
        text += "\n\n" + report.sweep_md(rows, points, out)
    (out / "report.md").write_text(text)
    if rows:
        report.figures(rows, out)
    info: dict[str, object] = {"suites": a.suites, "seed": a.seed, "worlds": a.worlds, "variants": dict(variants),
                               "jobs": a.jobs, "wall_s": round(wall, 1), "runs": len(rows)}
    if a.seeds:
        info["seeds"] = list(a.seeds)
    if points:
        info["sweep"] = points
    if stats is not None:
        info["cluster"] = msgspec.to_builtins(stats)
    if files:
        info["files"] = {wf.suite: [w.world for w in files if w.suite == wf.suite] for wf in files}
    if a.success != "goal+formation" or a.time_limit:
        info.update(success=a.success, time_limit_s=a.time_limit or None)
    (out / "eval.json").write_text(json.dumps(info, indent=1))


def _summary(a: argparse.Namespace, rows: list[dict[str, object]], wall: float, out: Path,
             names: tuple[str, ...]) -> int:
    from evaluate import report

    for (suite, variant), rs in sorted(report.by_variant(rows, names).items()):
        print(f"{suite} / {variant}: {report.rate(rs)}")
    lost = [r for r in rows if report.not_loaded(r)]
    for r in lost:
        print(f"fleet eval: did not load: {r['error']}", file=sys.stderr)
    per_min = 60 * len(rows) / max(wall, 1e-9)
    print(f"fleet eval: {len(rows)} runs in {wall:.0f} s ({per_min:.0f}/min) -> {out}/report.md")
    bad = _gates(rows, a.gate, names)
    for b in bad:
        print(f"fleet eval: gate missed: {b}", file=sys.stderr)
    return EXIT_FAILED if bad else 0
