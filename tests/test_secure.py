"""Access control: fleet secure init's credentials and rules, against real processes on loopback.

A secured fleet (mutual TLS with the fleet's own CA, a user and password per process, default-deny
rules in the router) runs exactly as an open one; a process without credentials, with a wrong
password or with another CA's certificate cannot join; an authenticated agent forging another
robot's command, pose, the formation or an operator request changes nothing.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fleet.linklog import LinkLog, world_env
from tests.conftest import ROOT, SCENARIOS, channels, fleet_up, run_fleet, wait_listening
from transport.bus import free_port

THREE = SCENARIOS / "fig8_three.toml"
PROBE = ROOT / "tests" / "zprobe.py"


def _fleet_channels(log: Path) -> dict[str, list[bytes]]:
    return {t: m for t, m in channels(log).items() if t.startswith("fleet/")}


@pytest.fixture(scope="module")
def secure_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("secure") / "creds"
    proc = run_fleet("secure", "init", str(THREE), "-o", str(d))
    assert proc.returncode == 0, proc.stderr
    return d


@pytest.fixture(scope="module")
def secured_run(secure_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("secured") / "run"
    s = fleet_up(str(THREE), out, "--secure", str(secure_dir), "--no-plot")
    assert s["success"] and s["collisions"] == 0, s
    assert json.loads((out / "run.json").read_text())["endpoint"].startswith("tls/127.0.0.1:")
    return out / "run.mcap"


def test_secure_init_writes_private_keys_and_default_deny_rules(secure_dir: Path) -> None:
    assert (secure_dir / "ca.key").stat().st_mode & 0o077 == 0
    assert (secure_dir / "agent-r1.key").stat().st_mode & 0o077 == 0
    router = json.loads((secure_dir / "router.json5").read_text())
    acl = router["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"
    puts = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["messages"] == ["put"]}
    assert puts["agent-r1-put"] == ["fleet/default/robot/r1/cmd", "fleet/default/robot/r1/state",
                                    "fleet/default/robot/r1/report"]  # its controller's recorded values
    assert puts["operator-put"] == ["fleet/default/formation/request"]
    assert "recorder-put" not in puts and "viewer-put" not in puts
    assert puts["bridge-r1-put"] == ["fleet/default/robot/r1/pose", "fleet/default/robot/r1/sonar"]
    again = run_fleet("secure", "init", str(THREE), "-o", str(secure_dir))
    assert again.returncode == 1 and "already holds a fleet CA" in again.stderr


def test_a_secured_fleet_records_exactly_what_an_open_one_does(secured_run: Path, tmp_path: Path) -> None:
    s = fleet_up(str(THREE), tmp_path / "open", "--no-plot", "--open")
    assert s["security"] == "open" and s["warnings"][0].startswith("run with --open")
    assert s["success"]
    assert _fleet_channels(secured_run) == _fleet_channels(tmp_path / "open" / "run.mcap")


def _probe(endpoint: str, config: str = "", *extra: str) -> subprocess.Popen[str]:
    cmd = [sys.executable, str(PROBE), endpoint, *(["--config", config] if config else []), *extra]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _result(p: subprocess.Popen[str]) -> dict:
    out, err = p.communicate(timeout=60)
    lines = out.strip().splitlines()
    assert lines, err
    return json.loads(lines[-1])


def test_no_credentials_a_wrong_password_or_another_ca_cannot_join(secure_dir: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"
    assert run_fleet("secure", "init", str(THREE), "-o", str(other)).returncode == 0
    agent = json.loads((secure_dir / "agent-r0.json5").read_text())
    no_password = json.loads(json.dumps(agent))
    del no_password["transport"]["auth"]
    wrong_password = json.loads(json.dumps(agent))
    wrong_password["transport"]["auth"]["usrpwd"]["password"] = "guessed"
    wrong_ca = json.loads((other / "agent-r0.json5").read_text())
    wrong_ca["transport"]["auth"] = agent["transport"]["auth"]  # the right password, the wrong certificate
    cases = {"no_password": no_password, "wrong_password": wrong_password, "wrong_ca": wrong_ca}
    for name, conf in cases.items():
        (tmp_path / f"{name}.json5").write_text(json.dumps(conf))
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    # with the zenoh log filter fleet up gives its world, read through the same counter (fleet.linklog)
    router = subprocess.Popen([sys.executable, "-m", "fleet", "router", "--listen", endpoint, "--zenoh-config",
                               str(secure_dir / "router.json5")], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, env=world_env(dict(os.environ)))
    router_log = io.BytesIO()
    links = LinkLog(router.stdout, router_log).start()  # zenoh's log goes to stdout
    try:
        wait_listening(f"tcp/127.0.0.1:{port}")
        probes = {"none": _probe(endpoint), "plain_tcp": _probe(f"tcp/127.0.0.1:{port}"),
                  "good": _probe(endpoint, str(secure_dir / "agent-r0.json5"))}
        probes |= {name: _probe(endpoint, str(tmp_path / f"{name}.json5")) for name in cases}
        results = {name: _result(p) for name, p in probes.items()}
    finally:
        router.terminate()
        router.wait(timeout=10)
        links.join()
    print(json.dumps(results, indent=1))
    assert results["good"]["connected"]  # the same probe with the right credentials is let in
    for name in ("none", "plain_tcp", *cases):
        assert not results[name]["connected"], name
        assert "cannot reach" in results[name]["error"]
    # each refusal counted, in the handshake (no certificate, another CA, not TLS) or after it (the password)
    assert links.refused >= 1 + len(("none", "plain_tcp", *cases)) and links.accepted == 1, links.counts()
    assert router_log.getvalue().startswith(b"zenoh refused a connection: ")  # the listener's own probe, in full


def _wait_line(p: subprocess.Popen[str]) -> dict:
    line = p.stdout.readline()  # type: ignore[union-attr]
    assert line, p.communicate(timeout=10)[1]
    return json.loads(line)


def test_an_authenticated_agent_cannot_steer_another_robot(secure_dir: Path, secured_run: Path,
                                                          tmp_path: Path) -> None:
    """r2's credentials forging r1's command and pose, the formation and a request: the run is the
    secured reference run, message for message, and nothing forged was recorded."""
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    cfg = {role: str(secure_dir / f"{role}.json5") for role in ("router", "recorder", "agent-r0", "agent-r1",
                                                                 "agent-r2")}
    logs = tmp_path / "logs"
    logs.mkdir()
    procs: dict[str, subprocess.Popen] = {}

    def start(name: str, *args: str) -> None:
        with open(logs / f"{name}.log", "w") as f:
            procs[name] = subprocess.Popen([sys.executable, "-m", "fleet", *args], cwd=ROOT,
                                           stdout=f if name != "world" else subprocess.PIPE, stderr=f, text=True)

    try:
        start("world", "world", str(THREE), "--listen", endpoint, "--zenoh-config", cfg["router"],
              "--wait-for", "recorder")
        wait_listening(f"tcp/127.0.0.1:{port}")
        intruder = procs["intruder"] = _probe(endpoint, cfg["agent-r2"], "--forge", "r1", "--seconds", "120")
        assert _wait_line(intruder)["connected"]
        start("recorder", "record", "--out", str(tmp_path / "run.mcap"), "--connect", endpoint,
              "--zenoh-config", cfg["recorder"])
        for rid in ("r0", "r1", "r2"):
            start(rid, "agent", "--id", rid, "--connect", endpoint, "--zenoh-config", cfg[f"agent-{rid}"])
        out, _ = procs["world"].communicate(timeout=240)
        summary = json.loads(out)
        seen = _result(intruder)
        for name, p in procs.items():
            assert p.wait(timeout=30) == 0, (name, (logs / f"{name}.log").read_text()[-2000:] if name in
                                             ("recorder", "r0", "r1", "r2") else "")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    print(json.dumps({"intruder": seen, "world_bad_messages": summary["bad_messages"]}))
    assert seen["ticks_seen"] > 100 and seen["forged"] == 4 * seen["ticks_seen"]  # it was in, and it tried
    assert summary["success"] and summary["bad_messages"] == 0  # nothing forged even reached the world
    got = _fleet_channels(tmp_path / "run.mcap")
    assert got == _fleet_channels(secured_run)  # r1 moved exactly as without the intruder; nothing else changed
    assert not any(b"0.777" in m for m in got["fleet/default/robot/r1/cmd"])
    assert "fleet/default/formation/request" not in got


def test_fleet_up_passes_one_zenoh_config_to_every_process(tmp_path: Path) -> None:
    """One file with a user/password dictionary (for the world, the router) and the credentials (for
    everyone else): a process that did not get it could not log in, and the run would fail."""
    (tmp_path / "passwords.txt").write_text("fleet:not-a-default\n")
    conf = {"transport": {"auth": {"usrpwd": {"user": "fleet", "password": "not-a-default",
                                              "dictionary_file": str(tmp_path / "passwords.txt")}}}}
    (tmp_path / "auth.json5").write_text(json.dumps(conf))
    s = fleet_up("two_robot_line", tmp_path / "run", "--zenoh-config", str(tmp_path / "auth.json5"), "--no-plot")
    assert s["success"] and s["exit_codes"] == {"world": 0, "recorder": 0, "r0": 0, "r1": 0}, s
    both = run_fleet("up", str(SCENARIOS / "two_robot_line.toml"), "--out", str(tmp_path / "x"), "--secure",
                     str(tmp_path), "--zenoh-config", str(tmp_path / "auth.json5"))
    assert both.returncode == 1 and "not --secure DIR and --zenoh-config FILE" in both.stderr


@pytest.mark.parametrize(("args", "needle"), [
    (["--open", "--secure", "DIR"], "give one of --secure DIR, --zenoh-config FILE and --open, not --secure DIR and"),
    (["--connect", "tcp/127.0.0.1:1"], "--connect joins a router it did not start, so it cannot make that fleet's"),
    (["--listen", "tcp/127.0.0.1:1"], "--listen tcp/127.0.0.1:1: fleet up is secured by default (mutual TLS)"),
])
def test_fleet_up_is_secured_one_way_at_a_time(tmp_path: Path, args: list[str], needle: str) -> None:
    """Per-run credentials by default; --secure DIR, --zenoh-config FILE or --open instead, one of them; what the
    default cannot secure (a router it did not start, a plain TCP listener) is refused before anything starts."""
    proc = run_fleet("up", str(SCENARIOS / "two_robot_line.toml"), "--out", str(tmp_path / "x"), *args, timeout=60)
    assert proc.returncode == 1 and needle in proc.stderr, proc.stderr
    assert not (tmp_path / "x").exists()
