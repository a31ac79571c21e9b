"""CLI of the arcos backend and pioneer-sim: one-line errors for bad options, help, no traceback."""

from __future__ import annotations

import socket

import pytest

from fleet.cli import main
from tests.conftest import SCENARIOS, run_fleet

LINE = str(SCENARIOS / "two_robot_line.toml")
OK = ["--robot", "r0=tcp://127.0.0.1:8101", "--robot", "r1=serial:///dev/ttyUSB0?baud=9600"]


@pytest.mark.parametrize(("args", "message"), [
    (["world", LINE, "--backend", "arcos", "--robot", "r0=tcp://127.0.0.1:8101", "--robot", "x9=tcp://h:1"],
     "no robot 'x9' in scenario two_robot_line (robots: r0, r1)"),
    (["world", LINE, "--backend", "arcos", "--robot", "r0=tcp://127.0.0.1:8101"], "missing: r1"),
    (["world", LINE, "--backend", "arcos", "--robot", "r0=udp://h:1", "--robot", "r1=tcp://h:2"], "bad robot URL"),
    (["world", LINE, "--robot", "r0=tcp://h:1"], "--robot needs --backend arcos"),
    (["world", LINE, "--backend", "arcos", *OK, "--clock", "lockstep"], "runs on the realtime clock"),
    (["up", LINE, "--backend", "arcos", "--robot", "r0"], "expected ID=URL"),
    (["up", LINE, "--backend", "arcos", *OK, "--robot", "r1=tcp://h:3"], "robot r1 is given twice"),
    (["pioneer-sim", LINE, "--drop-link", "r0=soon"], "bad --drop-link"),
])
def test_bad_options_are_one_line_errors(args: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fleet: error: ") and message in err[0]


def test_busy_port_and_no_traceback() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        proc = run_fleet("pioneer-sim", LINE, "--port", str(port), "--duration", "1", timeout=60)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert f"fleet: error: cannot listen on 127.0.0.1:{port} for robot r0" in proc.stderr


def test_unreachable_robot_fails_fast_without_traceback() -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = run_fleet("world", LINE, "--backend", "arcos", "--robot", f"r0=tcp://127.0.0.1:{port}",
                     "--robot", f"r1=tcp://127.0.0.1:{port}", "--link-timeout", "1", timeout=60)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "fleet: error: cannot reach robot r0 at tcp://127.0.0.1:" in proc.stderr


@pytest.mark.parametrize("cmd", [["pioneer-sim"], ["world"], ["up"], ["bridge"]])
def test_help_lists_the_backend_options(cmd: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*cmd, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    if cmd == ["pioneer-sim"]:
        assert "--port" in out
    elif cmd == ["bridge"]:
        assert "--robot ID=URL" in out and "--hold S" in out
    else:
        assert "--backend {sim,arcos,bridges}" in out and "--robot ID=URL" in out
    assert "--drop-link" not in out  # the test hook stays hidden
