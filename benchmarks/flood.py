"""What a flood of forgeries costs the processes of an open fleet: log growth and RSS growth per process.

A realtime world and two agents (two_robot_line, goal out of reach) on loopback. Two floods, one after
the other, from this script's own zenoh session:

* **huge**: 300 commands and 300 input frames whose robot id is 1 MB long (on r1's keys);
* **huge-2**: the same again (is the growth a high-water mark, or does it grow per flood?);
* **rate**: undecodable commands on r0's key at 10,000 a second for 20 s.

For each, it prints every process's log growth [bytes] and RSS growth [MB] (VmRSS of /proc, before the
flood and once the world has taken the last message). Goals: log growth <= 1 MB, RSS growth <= 20 MB.

    python benchmarks/flood.py [--seconds 20] [--rate 10000]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from schemas import keys  # noqa: E402
from schemas.codec import encode  # noqa: E402
from schemas.keys import DEFAULT_NS as NS  # noqa: E402
from schemas.messages import AgentInputs, Command, SonarScan  # noqa: E402
from transport.bus import BusOptions, free_port, make_config  # noqa: E402


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _spawn(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "fleet", *args], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=open(log, "wb"))


def _wait_pose(session: zenoh.Session, timeout_s: float = 60.0) -> None:
    """Until a pose of r0 arrives (the world took everything sent before it on the way)."""
    got: list[int] = []
    sub = session.declare_subscriber(keys.pose_key(NS, "r0"), lambda s: got.append(1))
    deadline = time.monotonic() + timeout_s
    while not got and time.monotonic() < deadline:
        time.sleep(0.05)
    sub.undeclare()


def _huge(session: zenoh.Session) -> int:
    huge, block = "r" * 1_000_000, zenoh.CongestionControl.BLOCK
    for k in range(300):
        session.put(keys.cmd_key(NS, "r1"), encode(Command(tick=k, t_ns=0, robot_id=huge, v_mps=0.5, w_radps=0.0)),
                    congestion_control=block)
        session.put(keys.inputs_key(NS, "r1"), encode(AgentInputs(
            tick=k, t_ns=0, robot_id=huge, dt_s=0.1, poses=(),
            sonar=SonarScan(tick=k, t_ns=0, robot_id=huge, ranges_m=(5.0,) * 16, max_range_m=5.0))),
            congestion_control=block)
    return 600


def _rate(session: zenoh.Session, seconds: float, rate: float) -> int:
    pub = session.declare_publisher(keys.cmd_key(NS, "r0"), congestion_control=zenoh.CongestionControl.BLOCK)
    t0, n = time.monotonic(), 0
    while (now := time.monotonic()) < t0 + seconds:
        due = int((now - t0) * rate)
        while n < due:
            pub.put(b"\x00not json")
            n += 1
        time.sleep(0.001)
    pub.undeclare()
    return n


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--rate", type=float, default=10_000.0)
    a = p.parse_args()
    d = Path(tempfile.mkdtemp(prefix="flood-"))
    text = (ROOT / "scenarios" / "two_robot_line.toml").read_text().replace("x_m = 8.0", "x_m = 500.0", 1)
    (d / "far.toml").write_text(text.replace("duration_s = 60", "duration_s = 3600"))
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs = {"world": _spawn(["world", str(d / "far.toml"), "--listen", ep, "--clock", "realtime"], d / "world.log")}
    time.sleep(2.0)  # the world listens (a benchmark: not a test)
    procs |= {r: _spawn(["agent", "--id", r, "--connect", ep], d / f"{r}.log") for r in ("r0", "r1")}
    logs = {name: d / f"{name}.log" for name in procs}
    rows = []
    try:
        with zenoh.open(make_config(BusOptions(mode="client", connect=(ep,)))) as session:
            _wait_pose(session)
            time.sleep(3.0)  # warmed up: the agents have run their first ticks
            floods = (("huge", lambda: _huge(session)), ("huge-2", lambda: _huge(session)),
                      ("rate", lambda: _rate(session, a.seconds, a.rate)))
            for name, flood in floods:
                rss0 = {n: rss_mb(pr.pid) for n, pr in procs.items()}
                size0 = {n: f.stat().st_size for n, f in logs.items()}
                t0 = time.monotonic()
                sent = flood()
                _wait_pose(session)
                dt = time.monotonic() - t0
                for n, pr in procs.items():
                    rows.append((name, sent, dt, n, logs[n].stat().st_size - size0[n], rss_mb(pr.pid) - rss0[n]))
    finally:
        for pr in procs.values():
            pr.terminate()
            pr.wait(timeout=30)
    print(f"{'flood':6} {'sent':>8} {'s':>6} {'process':8} {'log growth B':>13} {'RSS growth MB':>14}")
    for name, sent, dt, n, dlog, drss in rows:
        print(f"{name:6} {sent:8d} {dt:6.1f} {n:8} {dlog:13d} {drss:14.1f}")
    worst_log = max(r[4] for r in rows)
    worst_rss = max(r[5] for r in rows)
    print(f"worst log growth {worst_log} B (goal <= 1,000,000), worst RSS growth {worst_rss:.1f} MB (goal <= 20)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
