"""``fleet replay plot``: roles, time stamps, switches and faults on the figure, format from the
extension, --dpi, panels for a long scene, and a GIF with a bounded frame count."""

from __future__ import annotations

import struct
from pathlib import Path

import msgspec

from replay.golden import golden_path
from replay.mcapio import LogWriter
from replay.plot import MAX_ASPECT, panel_windows, plot_run
from schemas.messages import Event, Pose, WorldMap
from tests.conftest import run_fleet

NS = "fleet/default"


def _png_size(path: Path) -> tuple[int, int]:
    return struct.unpack(">II", path.read_bytes()[16:24])


def long_log(path: Path) -> Path:
    """A 30 m straight run of two robots with a formation switch at 2 s and a fault at 4 s."""
    with open(path, "wb") as f:
        w = LogWriter(f, NS)
        w.write(f"{NS}/world/map", 0, msgspec.json.encode(WorldMap(tick=0, t_ns=0, goal_x_m=30.0, goal_y_m=0.0)))
        for tick in range(301):
            t = tick * 100_000_000
            for rid, dy in (("r0", 0.0), ("r1", -1.0)):
                p = Pose(tick=tick, t_ns=t, robot_id=rid, x_m=tick * 0.1 + dy, y_m=dy * 0.5, theta_rad=0.0,
                         v_mps=1.0, w_radps=0.0)
                w.write(f"{NS}/robot/{rid}/pose", t, msgspec.json.encode(p))
            if tick in (20, 40):
                kind, detail, rid = ("formation", "triangle", "") if tick == 20 else ("late-command", "", "r1")
                ev = Event(tick=tick, t_ns=t, kind=kind, robot_id=rid, detail=detail)
                w.write(f"{NS}/event", t, msgspec.json.encode(ev))
        w.finish()
    return path


def test_svg_has_roles_time_stamps_and_events(tmp_path: Path) -> None:
    out = tmp_path / "fig.svg"
    proc = run_fleet("replay", "plot", str(golden_path("diamond")), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"wrote {out}"
    svg = out.read_text()
    for text in ("r0 (leader)", "r1 (follower)", "r3 (follower)", "t=0 s", "t=5 s", "t=10 s", "goal",
                 "goal not reached (duration), collisions 0"):
        assert text in svg, text
    log = long_log(tmp_path / "long.mcap")
    marked = tmp_path / "long.svg"
    assert run_fleet("replay", "plot", str(log), "-o", str(marked), "--every", "10").returncode == 0
    svg = marked.read_text()
    for text in ("triangle, t=2 s", "late-command", "formation switch", "fault event", "t=20 s", "no end event"):
        assert text in svg, text


def test_format_from_extension_and_dpi(tmp_path: Path) -> None:
    log = golden_path("two_robot_line")
    pdf, lo, hi = tmp_path / "f.pdf", tmp_path / "lo.png", tmp_path / "hi.png"
    for out, extra in ((pdf, []), (lo, []), (hi, ["--dpi", "200"])):
        proc = run_fleet("replay", "plot", str(log), "-o", str(out), *extra)
        assert proc.returncode == 0, proc.stderr
    assert pdf.read_bytes().startswith(b"%PDF")
    (w1, h1), (w2, h2) = _png_size(lo), _png_size(hi)
    assert abs(w2 - 2 * w1) <= 2 and abs(h2 - 2 * h1) <= 2
    bad = run_fleet("replay", "plot", str(log), "-o", str(tmp_path / "f.jpeg"))
    assert bad.returncode == 1
    assert bad.stderr.strip().splitlines() == [
        f"fleet: error: {tmp_path / 'f.jpeg'}: unknown image format '.jpeg'; use one of .png, .svg, .pdf"]


def test_long_scene_is_cut_into_panels_of_readable_aspect(tmp_path: Path) -> None:
    windows = panel_windows((-1.0, 31.0, -1.5, 1.5))
    assert len(windows) == 4
    assert windows[0][0] == -1.0 and windows[-1][1] == 31.0
    for x0, x1, y0, y1 in windows:
        assert (x1 - x0) / (y1 - y0) <= MAX_ASPECT * 1.1
    assert panel_windows((0.0, 20.0, -3.5, 3.5)) == [(0.0, 20.0, -3.5, 3.5)]
    png = tmp_path / "long.png"
    plot_run(long_log(tmp_path / "long.mcap"), png)  # fleet up's call: positional log and png
    w, h = _png_size(png)
    assert h >= 0.5 * w  # four stacked panels, not a 30:3 strip


def test_animate_writes_a_gif_with_a_bounded_frame_count(tmp_path: Path) -> None:
    from PIL import Image

    gif, png = tmp_path / "run.gif", tmp_path / "run.png"
    proc = run_fleet("replay", "plot", str(golden_path("diamond")), "--animate", str(gif), "--frames", "24",
                     "-o", str(png))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0].startswith(f"wrote {gif}: 24 frames at 10 fps in ")
    assert proc.stdout.splitlines()[1] == f"wrote {png}"
    with Image.open(gif) as im:
        assert im.n_frames == 24 and im.format == "GIF"
    only = run_fleet("replay", "plot", str(golden_path("diamond")), "--animate", str(tmp_path / "x.gif"),
                     "--frames", "5")
    assert only.returncode == 0 and len(only.stdout.splitlines()) == 1  # no figure unless -o is given
    for args, needle in ((["--animate", str(tmp_path / "x.mp4")], "--animate writes a GIF"),
                         (["--animate", str(gif), "--frames", "0"], "--frames must be 1..600")):
        bad = run_fleet("replay", "plot", str(golden_path("diamond")), *args)
        assert bad.returncode == 1 and needle in bad.stderr and "Traceback" not in bad.stderr
