"""docs/CLI.md is generated from the argument parser and up to date; it names every command and option."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from fleet import clidoc
from fleet.cli import build_parser
from tests.conftest import ROOT


def _module(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fleet.clidoc", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, check=False)


def test_committed_cli_reference_is_what_the_generator_writes(tmp_path: Path) -> None:
    ok = _module("--check")
    assert ok.returncode == 0, ok.stdout + " (run: python -m fleet.clidoc, then commit docs/CLI.md)"
    out = tmp_path / "CLI.md"
    assert _module("-o", str(out)).returncode == 0
    assert out.read_text(encoding="utf-8") == (ROOT / "docs" / "CLI.md").read_text(encoding="utf-8")
    out.write_text(out.read_text(encoding="utf-8").replace("--no-plot", "--no-plots"), encoding="utf-8")
    stale = _module("--check", "-o", str(out))
    assert stale.returncode == 3 and "out of date" in stale.stdout


def test_every_command_and_visible_option_is_documented() -> None:
    text = clidoc.render()
    seen = 0
    for _, _, sub in clidoc._subcommands(build_parser()):
        section = text.split(f"\n## {sub.prog}\n", 1)[1].split("\n## ", 1)[0]
        for action in sub._actions:
            if action.help is argparse.SUPPRESS or isinstance(action, argparse._SubParsersAction):
                continue
            for flag in action.option_strings or [action.metavar or action.dest]:
                if flag in ("-h", "--help"):
                    continue
                assert f"`{flag}`" in section, f"{sub.prog}: {flag}"
                seen += 1
    assert seen > 100  # the walk reached the nested replay, secure and formation commands
    assert "--kill-agent" not in text and "--ready-file" not in text  # hidden test hooks stay hidden


def _commands(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def test_a_fleet_process_builds_only_the_core_commands_and_they_are_the_same() -> None:
    """An agent, the world or the recorder builds only the CORE parsers (fleet.cli.main): each of them gives
    the same help and usage as in the whole command line, and the other commands' modules are not imported."""
    from fleet.cli import CORE

    full, core = _commands(build_parser()), _commands(build_parser(core_only=True))
    assert sorted(core) == sorted(CORE) and set(CORE) < set(full)
    for name in CORE:
        assert core[name].format_help() == full[name].format_help(), name
    code = ("import sys; from fleet.cli import build_parser; build_parser(core_only=True); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('evaluate', 'arcos') "
            "or m in ('fleet.calibrate', 'fleet.controller_cli', 'replay.compare_sim', 'replay.cli')))")
    got = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60,
                         check=True)
    assert got.stdout.strip() == "[]", got.stdout
    agent = subprocess.run([sys.executable, "-m", "fleet", "agent"], cwd=ROOT, capture_output=True, text=True,
                           timeout=60, check=False)
    assert agent.returncode == 2 and "fleet agent: error: the following arguments are required: --id" in agent.stderr
