"""Access control for bridges: a secured bridges run with ``fleet secure init``'s per-role configs.

Each bridge runs with its own role (``bridge-r0``, ``bridge-r1``): the router lets it publish its
robot's pose and sonar, watch the tick, its robot's command and pose, and hold its token, and the
run reaches its goal. An intruder holding bridge-r0's credentials forges r1's pose and command, a
formation and a request every tick: none of it reaches anyone, nor the log.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from replay.mcapio import read_log
from schemas.codec import decode
from tests.conftest import ROOT, run_fleet, wait_listening
from tests.test_bridge import LINE, NS, _pioneer_sim, procs  # noqa: F401 - procs is a fixture
from transport.bus import free_port

PROBE = ROOT / "tests" / "zprobe.py"


def wait_for_text(path: Path, text: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in path.read_text():
        assert time.monotonic() < deadline, path.read_text()[-2000:]
        time.sleep(0.1)


def _start(started: dict, logs: Path, name: str, *args: str) -> None:
    with (logs / f"{name}.log").open("w") as f:
        started[name] = subprocess.Popen([sys.executable, "-m", "fleet", *args], cwd=ROOT, stdout=f,
                                       stderr=subprocess.STDOUT, text=True)


def test_a_bridge_cannot_publish_another_robots_readings(tmp_path: Path, procs: dict) -> None:  # noqa: F811
    creds = tmp_path / "creds"
    assert run_fleet("secure", "init", LINE, "-o", str(creds)).returncode == 0
    cfg = {p.stem: str(p) for p in creds.glob("*.json5")}
    assert {"bridge-r0", "bridge-r1", "world", "router"} <= set(cfg)
    urls = _pioneer_sim(procs, tmp_path, 120)
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    _start(procs, tmp_path, "world", "world", LINE, "--backend", "bridges", "--listen", ep, "--zenoh-config",
           cfg["router"], "--wait-for", "recorder", "--summary", str(tmp_path / "world.json"))
    wait_listening(f"tcp/127.0.0.1:{port}")
    _start(procs, tmp_path, "recorder", "record", "--out", str(tmp_path / "run.mcap"), "--connect", ep,
           "--zenoh-config", cfg["recorder"])
    for rid, url in urls.items():
        _start(procs, tmp_path, f"bridge-{rid}", "bridge", LINE, "--robot", f"{rid}={url}", "--connect", ep,
               "--zenoh-config", cfg[f"bridge-{rid}"])
        _start(procs, tmp_path, f"agent-{rid}", "agent", "--id", rid, "--connect", ep, "--zenoh-config",
               cfg[f"agent-{rid}"])
    wait_for_text(tmp_path / "world.log", "up: running", 120)  # ticks flow: the intruder tries for 15 s
    # (bridge-r0 may not watch the events, so it would not see the end: it stops after 15 s)
    intruder = subprocess.Popen([sys.executable, str(PROBE), ep, "--config", cfg["bridge-r0"], "--forge", "r1",
                                 "--seconds", "15"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
    procs["intruder"] = intruder  # type: ignore[assignment]
    assert json.loads(intruder.stdout.readline())["connected"]  # type: ignore[union-attr]
    assert procs["world"].wait(timeout=150) == 0, (tmp_path / "world.log").read_text()[-3000:]
    out, _ = intruder.communicate(timeout=60)
    seen = json.loads(out.strip().splitlines()[-1])
    for name, p in procs.items():
        if name not in ("pioneer-sim", "intruder"):
            assert p.wait(timeout=30) == 0, (name, (tmp_path / f"{name}.log").read_text()[-2000:])
    s = json.loads((tmp_path / "world.json").read_text())
    print("\nbridges secured:", json.dumps({"intruder": seen, "world_bad_messages": s["bad_messages"],
                                            "links": s["links"]}))
    assert seen["ticks_seen"] > 50 and seen["forged"] == 4 * seen["ticks_seen"]  # it was in, and it tried
    assert s["success"] and s["collisions"] == 0 and set(s["faults_by_kind"]) <= {"agent-silent"}, s  # no bridge fault
    assert all(link["dropped"] == 0 and link["readings"] + link["filled"] >= s["ticks"] - 1
               for link in s["links"].values()), s
    for rid in urls:  # each bridge did its whole job under its role
        b = json.loads((tmp_path / f"bridge-{rid}.log").read_text().splitlines()[-1])
        assert b["published"] == s["ticks"] and b["commands"] >= s["ticks"] - 1, b
    log: dict[str, list] = {}
    for m in read_log(tmp_path / "run.mcap"):
        if m.topic.startswith(NS + "/"):
            log.setdefault(m.topic, []).append(decode(NS, m.topic, m.data))
    # r1's bridge's, one a tick, and the world's own for a tick whose reading came late (under load: the
    # world fills it with the last pose so the others' ticks complete; the late one is recorded too);
    # none of the intruder's
    assert len(log[f"{NS}/robot/r1/pose"]) == s["ticks"] + s["links"]["r1"]["filled"], s["links"]
    assert all(p.x_m > -30.0 for p in log[f"{NS}/robot/r1/pose"])
    assert not any(c.w_radps == 0.777 for c in log[f"{NS}/robot/r1/cmd"])
    assert f"{NS}/formation/request" not in log
