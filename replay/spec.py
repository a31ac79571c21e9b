"""What a log says about its run (scenario, seed, clock, namespace), and ``--set`` parameter overrides.

A log is self-contained: its "run" metadata holds the scenario TOML text, the seed, the clock,
the namespace and the package versions. Replay decodes the TOML again with today's code
(``schemas.config.decode_scenario``), so a changed default is a behaviour change it can catch.
"""

from __future__ import annotations

import difflib
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import msgspec
from mcap.summary import Summary

from replay.mcapio import log_ns, read_metadata, read_summary
from replay.runinfo import run_meta
from schemas.config import OdometryModel, Scenario, decode_scenario, load_scenario
from schemas.errors import ConfigError, FleetError
from schemas.runinfo import parse_run_info


class RunSpec(msgspec.Struct, frozen=True, kw_only=True):
    """Everything replay needs to rebuild a run."""

    scenario: Scenario
    seed: int
    clock: str
    ns: str
    meta: dict[str, str]


def load_spec(log: str | Path, sets: Sequence[str] = (), summary: Summary | None = None) -> RunSpec:
    """The run of ``log``, with ``sets`` (``KEY=VALUE``) applied to its scenario.

    Raises:
        FleetError: unreadable log, no run metadata, a bad scenario or a bad ``--set``.
    """
    meta = read_metadata(log).get("run", {})
    if not meta.get("scenario_toml"):
        raise FleetError(f"{log}: no scenario in the log's run metadata: it cannot be replayed")
    try:
        info = parse_run_info(meta, f"{log} (run metadata)")
        scn = decode_scenario(info.scenario_toml, f"{log} (run.scenario_toml)")
        if "duration_s" in meta:
            scn = msgspec.structs.replace(scn, duration_s=info.duration_s)
        seed = info.seed if "seed" in meta else scn.seed
    except ConfigError as exc:
        raise FleetError(f"{log}: bad run metadata: {exc}") from None
    scn = apply_sets(scn, sets)
    _check_controllers(log, info.controllers, scn)
    ns = log_ns(summary or read_summary(log), meta)
    return RunSpec(scenario=scn, seed=seed, clock=info.clock if "clock" in meta else scn.clock, ns=ns, meta=meta)


def _check_controllers(log: str | Path, recorded: dict[str, dict[str, dict[str, Any]]], scn: Scenario) -> None:
    """The controllers the log was recorded with are installed, at the recorded version (unless a
    ``--set`` replaced them).

    Raises:
        FleetError: one that cannot be found or loaded, or of another version.
    """
    from pioneer_fleet.registry import ROLES, ControllerError, resolve
    from schemas.config import controller_specs

    ids = {r.id for r in scn.robots}
    for rid, roles in sorted(recorded.items()):
        now = dict(zip(ROLES, controller_specs(scn, rid), strict=True)) if rid in ids else {}
        for role, then in sorted(roles.items()):
            if role not in now or now[role].name != then.get("name"):
                continue  # not run any more (a --set chose another controller)
            try:
                ctrl = resolve(str(then.get("name", "")), role)
            except ControllerError as exc:
                raise FleetError(f"{log}: recorded with {role} controller {then.get('name')!r} version "
                                 f"{then.get('version')} for {rid}, which cannot be loaded here: {exc}") from None
            if ctrl.version != str(then.get("version")):
                raise FleetError(f"{log}: recorded with {role} controller {then.get('name')!r} version "
                                 f"{then.get('version')} for {rid}; version {ctrl.version} is installed: its outputs "
                                 f"are not comparable (install version {then.get('version')})")


def param_paths(node: Any, prefix: str = "") -> list[str]:
    """Every leaf parameter path of a builtins tree: ``follower.k1_ps``, ``robots[1].x_m``, ..."""
    if isinstance(node, dict):
        out = []
        for k, v in node.items():
            out += param_paths(v, f"{prefix}.{k}" if prefix else k)
        return out
    if isinstance(node, list) and node and all(isinstance(v, dict) for v in node):
        return [p for i, v in enumerate(node) for p in param_paths(v, f"{prefix}[{i}]")]
    return [prefix]


def _suggest(key: str, paths: list[str]) -> str:
    near = [p for p in paths if p.startswith(key) or p.endswith("." + key)]
    close = near[:1] or difflib.get_close_matches(key, paths, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


_KEY_RE = re.compile(r"^[A-Za-z_]\w*(\[\d+\])*(\.[A-Za-z_]\w*(\[\d+\])*)*$")
_STEP_RE = re.compile(r"([A-Za-z_]\w*)|\[(\d+)\]")


def _has(node: Any, step: str | int) -> bool:
    if isinstance(node, dict):
        return step in node
    return isinstance(node, list) and isinstance(step, int) and step < len(node)


def _locate(data: dict[str, Any], key: str) -> tuple[Any, str | int]:
    """The container holding parameter ``key`` and the last step into it.

    Raises:
        FleetError: no such parameter (with the nearest name), or it is a table, not a value.
    """
    node: Any = data
    steps: list[str | int] = [m.group(1) or int(m.group(2)) for m in _STEP_RE.finditer(key)]
    for i, step in enumerate(steps):
        if not _KEY_RE.fullmatch(key) or not _has(node, step):
            raise FleetError(f"--set: unknown parameter {key!r}{_suggest(key, param_paths(data))}")
        if i < len(steps) - 1:
            node = node[step]
    last = steps[-1]
    if isinstance(node[last], dict):
        example = param_paths(node[last], key)[0]
        raise FleetError(f"--set: {key!r} is a table, not a value; set one of its fields, e.g. {example!r}")
    return node, last


_CONTROLLER_KEY = re.compile(r"^(?P<table>leader|follower|robots\[\d+\])\.(?P<field>controller"
                             r"|controller_params\.[A-Za-z_]\w*)$")
"""A controller (``follower.controller=pkg.mod:Law``) or one of its parameters
(``follower.controller_params.k=2``): fields absent from a scenario until set, so set here."""


_ODOMETRY_KEY = re.compile(r"^(?P<table>robots\[\d+\]\.|)odometry\.[A-Za-z_]\w*$")
"""A field of an odometry error model (``odometry.mode=constant``, ``robots[1].odometry.x_error=0.02``):
a table absent from a scenario until set, so made here with its defaults."""


def _odometry_table(data: dict[str, Any], m: re.Match[str]) -> None:
    """Make the odometry table ``m`` names (with the model's defaults) if the scenario has none."""
    node: Any = data
    for s in _STEP_RE.finditer(m.group("table")):
        step = s.group(1) or int(s.group(2))
        if not _has(node, step):
            return  # _locate names the unknown parameter
        node = node[step]
    if isinstance(node, dict) and "odometry" not in node:
        node["odometry"] = msgspec.to_builtins(OdometryModel())


def _controller_slot(data: dict[str, Any], key: str, m: re.Match[str]) -> tuple[dict[str, Any], str]:
    """The table holding a controller field of ``key``, created if need be, and the field's name."""
    steps = [s.group(1) or int(s.group(2)) for s in _STEP_RE.finditer(m.group("table"))]
    node: Any = data
    for step in steps:
        if not _has(node, step):
            raise FleetError(f"--set: unknown parameter {key!r}{_suggest(key, param_paths(data))}")
        node = node[step]
    field = m.group("field")
    if field == "controller":
        return node, "controller"
    params = node.setdefault("controller_params", {})
    return params, field.split(".", 1)[1]


def _value(raw: str, current: Any) -> Any:
    """``raw`` as the type of ``current``: strings stay text, the rest is read as JSON (1.2, true, [0, 1])."""
    if isinstance(current, str):
        return raw
    try:
        return msgspec.json.decode(raw.encode())
    except msgspec.DecodeError:
        return raw  # the type check below reports it


def _inline(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_inline(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_inline(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    return repr(v)


def to_toml(data: dict[str, Any]) -> str:
    """A builtins tree (no None, finite floats) as TOML text, one ``key = inline value`` per line."""
    return "".join(f"{k} = {_inline(v)}\n" for k, v in data.items())


def apply_sets(scn: Scenario, sets: Sequence[str]) -> Scenario:
    """``scn`` with each ``KEY=VALUE`` of ``sets`` applied, type-checked and validated.

    Raises:
        FleetError: a malformed item, an unknown key (with a suggestion) or a bad value.
    """
    if not sets:
        return scn
    data = msgspec.json.decode(msgspec.json.encode(scn))  # plain dicts and lists
    for item in sets:
        key, sep, raw = item.partition("=")
        key, raw = key.strip(), raw.strip()
        if not sep or not key:
            raise FleetError(f"--set {item!r}: expected KEY=VALUE, e.g. follower.k1_ps=1.2")
        if (ctrl := _CONTROLLER_KEY.fullmatch(key)) is not None:
            node, last = _controller_slot(data, key, ctrl)
            node[last] = _value(raw, "" if last == "controller" else None)
        else:
            if (odo := _ODOMETRY_KEY.fullmatch(key)) is not None:
                _odometry_table(data, odo)
            node, last = _locate(data, key)
            node[last] = _value(raw, node[last])
        try:
            msgspec.convert(data, Scenario)
        except msgspec.ValidationError as exc:
            what = re.sub(r"\s*- at `\$[^`]*`", "", str(exc))
            raise FleetError(f"--set {key}={raw}: {what}") from None
    try:
        return decode_scenario(to_toml(data), "scenario with --set")
    except ConfigError as exc:
        raise FleetError("--set: " + re.sub(r"^scenario with --set(:\d+)?: ", "", str(exc))) from None


def spec_from_scenario(path: str | Path, seed: int | None = None, ns: str = "fleet/default") -> RunSpec:
    """A run of a scenario file described as ``fleet world`` describes it (for resim without a log).

    Raises:
        ConfigError: the scenario file is missing or invalid.
    """
    p = Path(path)
    scn = load_scenario(p)
    seed = scn.seed if seed is None else seed
    meta = run_meta(scn, p.name, p.read_text(), seed, scn.clock, ns).metadata()
    return RunSpec(scenario=scn, seed=seed, clock=scn.clock, ns=ns, meta=meta)


def _leaves(node: Any) -> dict[str, Any]:
    """Leaf path -> value of a builtins tree (paths as ``param_paths`` names them)."""
    out: dict[str, Any] = {}
    for path in param_paths(node):
        value = node
        for m in _STEP_RE.finditer(path):
            value = value[m.group(1) or int(m.group(2))]
        out[path] = value
    return out


def parameter_drift(spec: RunSpec, sets: Sequence[str] = ()) -> list[str]:
    """Parameters that differ from those the log recorded (other than ``sets``): new code defaults.

    Logs record every parameter as resolved at record time ("parameters" metadata); replay
    decodes the scenario TOML with today's defaults. Returns ``path recorded->now`` items.
    """
    text = spec.meta.get("parameters", "")
    if not text:
        return []
    try:
        then = _leaves(msgspec.json.decode(text))
    except msgspec.DecodeError:
        return []
    now = _leaves(msgspec.json.decode(msgspec.json.encode(spec.scenario)))
    skip = {s.partition("=")[0].strip() for s in sets} | {"duration_s", "seed"}
    return [f"{k} {then.get(k, '(none)')}->{now.get(k, '(none)')}" for k in sorted(set(then) | set(now))
            if k not in skip and then.get(k) != now.get(k)]
