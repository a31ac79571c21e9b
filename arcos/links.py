"""The arcos backend's I/O: one worker thread per robot owns its ArcosLink; a LinkPool holds them.

A worker connects (SYNC0/1/2, OPEN, ENABLE 1, SONAR 1; with a MobileSim peer also SIM_STAT 1 for
the true pose to anchor the session at, then SIM_STAT 2 for a true pose with every SIP), then
loops: read SIPs (kept with their odometry for the coordinator's next ``take``), send the newest
command as VEL + RVEL, apply ARIA's 500 ms keep-alive (VEL/RVEL re-sent, PULSE when held), and
hold the robot stopped if no fresh command came for ``hold_after_s``. Over a transport that allows it
(``concurrent_write``: TCP, a pty; not a serial port, whose write waits for the line) a new command is
sent at once, from the coordinator's thread (under the link's write lock), not at the worker's next
poll: a poll's wait (up to ``poll_s``) would make a command miss the robot's next SIP cycle for some
phases of the world's tick against the robot's cycle, a whole tick more delay for the whole run
(docs/CALIBRATION.md).
A lost link (read/write error, peer closed, no SIP for ``sip_timeout_s``: a dead serial line is silent) is reported as a
``link-lost`` event, closed, and retried with exponential back-off; the robot is held stopped
until the coordinator's next command after the new session. Nothing the robot sends can crash a worker: bad bytes are
resynchronised and counted by the link, anything else ends the session as a lost link.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

from arcos import packet as P
from arcos.address import RobotAddress, parse_robot_specs
from arcos.bridge import ArcosRun
from arcos.client import ArcosLink
from arcos.packet import ArcosError
from arcos.sip import Sip
from arcos.track import LinkReport, Sample
from arcos.transport import Transport, open_transport
from schemas.config import Scenario
from schemas.errors import FleetError

log = logging.getLogger("fleet.arcos")
Opener = Callable[[RobotAddress], Transport]
MAX_PENDING = 600  # SIPs kept for the next take(): 60 s at 10 Hz


class Backoff:
    """Retry delays: ``first_s``, doubling per failed attempt, capped at ``max_s``."""

    def __init__(self, first_s: float = 0.25, max_s: float = 4.0) -> None:
        self.first_s, self.max_s = first_s, max_s

    def delay(self, attempt: int) -> float:
        """Delay before retry number ``attempt`` (1-based)."""
        return min(self.max_s, math.ldexp(self.first_s, max(0, attempt - 1)))


class RobotLink:
    """One robot's link, served by a daemon thread; every public method is thread-safe."""

    def __init__(self, robot_id: str, address: RobotAddress, *, opener: Opener = open_transport,
                 backoff: Backoff | None = None, sip_timeout_s: float = 1.0, hold_after_s: float = 0.5,
                 poll_s: float = 0.02, link_options: dict[str, float] | None = None,
                 start_pose: tuple[float, float, float] | None = None, stream_truth: bool = True) -> None:
        """``start_pose`` (m, m, rad): where a MobileSim peer is placed at the first session;
        ``stream_truth``: ask a MobileSim peer for its true pose with every SIP (SIM_STAT 2), the
        run's ground truth beside the odometry."""
        self.robot_id, self.address, self.opener = robot_id, address, opener
        self.start_pose, self.stream_truth = start_pose, stream_truth
        self.true_pose: tuple[float, float, float] | None = None  # MobileSim's, at the current session's start
        self.backoff = backoff or Backoff()
        self.sip_timeout_s, self.hold_after_s, self.poll_s = sip_timeout_s, hold_after_s, poll_s
        self.link_options = link_options or {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.up_once = threading.Event()
        self._samples: list[Sample] = []
        self._events: list[tuple[str, str]] = []
        self._up = False
        self._cmd: tuple[int, float, float, float] | None = None  # (seq, v, w, monotonic time)
        self._seq = 0  # command sequence number, never reused
        self._base = (0, 0)  # bad_checksum, bad_sips of the sessions before the current one
        self._io = threading.Lock()  # every send on the session, from the worker or command()
        self._live: ArcosLink | None = None  # the session being served (under _io)
        self._sent_seq, self._held = 0, True  # the last command sent on it, held stopped (under _io)
        self.counters = {"sessions": 0, "sips": 0, "bad_checksum": 0, "bad_sips": 0, "failed_connects": 0}
        self.last_error = ""
        self.robot_name = ""
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"arcos-{robot_id}")

    def start(self) -> None:
        """Start the worker (it connects in the background)."""
        self._thread.start()

    def command(self, v_mps: float, w_radps: float) -> None:
        """The newest velocity command: sent at once on the open session if its transport allows it
        (``concurrent_write``), else by the worker within ``poll_s``."""
        with self._lock:
            self._seq += 1
            self._cmd = (self._seq, v_mps, w_radps, time.monotonic())
        try:
            self._drive_live(coordinator=True)
        except Exception:  # a broken link: the worker's next read or write reports it
            log.debug("robot %s: command not sent now; the worker will find the link's fault", self.robot_id)

    def hold(self) -> None:
        """Hold the robot stopped (VEL 0, RVEL 0, then PULSEs)."""
        with self._lock:
            self._cmd = None

    def take(self) -> LinkReport:
        """Everything received since the last call."""
        with self._lock:
            report = LinkReport(up=self._up, samples=tuple(self._samples), events=tuple(self._events))
            self._samples, self._events = [], []
        return report

    def stats(self) -> dict[str, object]:
        """Counters for the run summary."""
        with self._lock:
            return {"url": self.address.url, "robot": self.robot_name, "up": self._up, **self.counters,
                    "reconnects": max(0, self.counters["sessions"] - 1), "last_error": self.last_error}

    def request_stop(self) -> None:
        """Ask the worker to stop without waiting for it."""
        self._stop.set()

    def stop(self, timeout_s: float = 3.0) -> None:
        """Stop the worker and wait for it: the open session gets E-STOP then CLOSE."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def _note(self, kind: str, detail: str, up: bool) -> None:
        with self._lock:
            self._events.append((kind, detail))
            self._up = up
        (log.info if up else log.warning)("robot %s: %s: %s", self.robot_id, kind, detail)

    def _run(self) -> None:
        while not self._stop.is_set():
            link = self._connect()
            if link is None:
                return
            self._serve(link)

    def _connect(self) -> ArcosLink | None:
        """Connect, retrying with back-off until it works or the worker is stopped."""
        attempt = 0
        while not self._stop.is_set():
            transport: Transport | None = None
            try:
                transport = self.opener(self.address)
                link = ArcosLink(transport, **self.link_options)  # type: ignore[arg-type]
                robot = link.connect()
            except Exception as exc:  # whatever the robot or the OS does, retry later
                if transport is not None:
                    transport.close()
                attempt += 1
                with self._lock:
                    self.counters["failed_connects"] += 1
                    self.last_error = str(exc)
                log.debug("robot %s: connect attempt %d failed: %s", self.robot_id, attempt, exc)
                self._stop.wait(self.backoff.delay(attempt))
                continue
            true_pose = self._mobilesim_pose(link, robot.name)
            with self._lock:
                self.counters["sessions"] += 1
                self._base = (self.counters["bad_checksum"], self.counters["bad_sips"])
                self.robot_name = robot.name
                self._cmd = None  # held until the coordinator's next command
                self.true_pose = true_pose
            self._note("link-up", f"{self.address.url}: {robot.name} {robot.robot_class} {robot.subclass}, "
                       f"session {self.counters['sessions']}", up=True)
            if true_pose is not None:
                x, y, th = true_pose
                self._note("true-pose", f"MobileSim SIMSTAT: x {x:.3f} m, y {y:.3f} m, th {math.degrees(th):.0f} deg",
                           up=True)
            self.up_once.set()
            return link
        return None

    def _mobilesim_pose(self, link: ArcosLink, name: str) -> tuple[float, float, float] | None:
        """With a MobileSim peer: place the robot at its start pose on the first session
        (SIM_SET_POSE), and read its true pose (SIM_STAT) on every session; None otherwise."""
        if name != "MobileSim":
            return None
        if self.counters["sessions"] == 0 and self.start_pose is not None:
            link.set_sim_pose(*self.start_pose)
        pose = link.sim_stat(1.0)
        if pose is None:
            log.warning("robot %s: MobileSim sent no SIMSTAT; odometry anchored at the last believed pose",
                        self.robot_id)
        elif self.stream_truth:
            link.send(P.SIM_STAT, 2)  # a SIMSTAT before every SIP: the true pose beside the odometry
        return pose

    def _serve(self, link: ArcosLink) -> None:
        """Run one session until it is lost (reported, then closed) or the worker stops."""
        last_sip = time.monotonic()
        with self._io:
            self._live, self._sent_seq, self._held = link, 0, True
        try:
            while not self._stop.is_set():
                sips = link.poll(self.poll_s)
                now = time.monotonic()
                if sips:
                    last_sip = now
                    self._keep(link, sips)
                elif now - last_sip > self.sip_timeout_s:
                    raise ArcosError(f"no SIP for {self.sip_timeout_s:.1f} s")
                self._drive_live()
        except Exception as exc:  # a lost link, or anything else: the bridge goes on
            with self._lock:
                self.last_error = str(exc) or type(exc).__name__
            self._note("link-lost", f"{self.address.url}: {self.last_error}; robot held stopped, reconnecting",
                       up=False)
        finally:
            with self._io:
                self._live = None
                link.close()  # E-STOP then CLOSE, best effort

    def _keep(self, link: ArcosLink, sips: list[Sip]) -> None:
        session = self.counters["sessions"]
        with self._lock:
            true = self.true_pose
            self._samples += [Sample(session, odom, s, true, seen) for odom, s, seen in zip(
                link.poses, sips, link.truths, strict=True)]
            del self._samples[:-MAX_PENDING]  # nobody took them (the world waits for its agents): keep the newest
            self.counters["sips"] += len(sips)
            self.counters["bad_checksum"] = self._base[0] + link.reader.bad_checksum
            self.counters["bad_sips"] = self._base[1] + link.bad_sips

    def _drive_live(self, coordinator: bool = False) -> None:
        """:meth:`_drive` on the session being served, if any; from the ``coordinator``'s thread only over a
        transport that allows it."""
        with self._io:
            live = self._live
            if live is None or (coordinator and not getattr(live.transport, "concurrent_write", False)):
                return
            self._sent_seq, self._held = self._drive(live, time.monotonic(), self._sent_seq, self._held)

    def _drive(self, link: ArcosLink, now: float, sent_seq: int, held: bool) -> tuple[int, bool]:
        """Send a new command, or hold when none is fresh; then the keep-alive rule."""
        with self._lock:
            cmd = self._cmd
        if cmd is not None and now - cmd[3] <= self.hold_after_s:
            if cmd[0] != sent_seq:
                link.send_velocity(cmd[1], cmd[2], now)
                sent_seq, held = cmd[0], False
        elif not held:
            link.hold(now)
            held = True
        link.tick(now)
        return sent_seq, held


class LinkPool:
    """Every robot's RobotLink, behind the coordinator's LinkSource interface."""

    def __init__(self, addresses: dict[str, RobotAddress], starts: dict[str, tuple[float, float, float]] | None = None,
                 **link_kw: object) -> None:
        starts = starts or {}
        self.links = {rid: RobotLink(rid, addr, start_pose=starts.get(rid), **link_kw)  # type: ignore[arg-type]
                      for rid, addr in addresses.items()}

    def start(self, timeout_s: float, stop: Callable[[], bool] = lambda: False) -> None:
        """Start every worker and wait until each has had a first session.

        Raises:
            FleetError: some robots were not reached within ``timeout_s``, or ``stop()`` became
                true while waiting (all links are then closed).
        """
        for link in self.links.values():
            link.start()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not all(link.up_once.is_set() for link in self.links.values()):
            if stop():
                self.close()
                raise FleetError("interrupted while connecting to the robots")
            time.sleep(0.05)
        down = [link for link in self.links.values() if not link.up_once.is_set()]
        if down:
            self.close()
            why = "; ".join(f"{d.robot_id} at {d.address.url}: {d.last_error or 'no answer'}" for d in down)
            raise FleetError(f"cannot reach robot {why} (after {timeout_s:.0f} s)")

    def take(self) -> dict[str, LinkReport]:
        """Each link's report since the last call."""
        return {rid: link.take() for rid, link in self.links.items()}

    def command(self, robot_id: str, v_mps: float, w_radps: float) -> None:
        """Drive one robot."""
        self.links[robot_id].command(v_mps, w_radps)

    def hold(self, robot_id: str) -> None:
        """Hold one robot stopped."""
        self.links[robot_id].hold()

    def stats(self) -> dict[str, dict[str, object]]:
        """Per robot counters."""
        return {rid: link.stats() for rid, link in self.links.items()}

    def close(self) -> None:
        """Stop every worker (E-STOP, CLOSE); the workers stop in parallel."""
        for link in self.links.values():
            link.request_stop()
        for link in self.links.values():
            link.stop()


def start_arcos_run(scn: Scenario, seed: int, ns: str, specs: tuple[str, ...], timeout_s: float = 20.0,
                    stop: object = None) -> ArcosRun:
    """Parse the ``--robot`` specs, connect every robot and return the run coordinator.

    ``stop``: a flag (e.g. a StopFlag) whose truth aborts the wait for the first sessions.

    Raises:
        FleetError: a bad spec, a robot not reached within ``timeout_s``, or ``stop`` while connecting.
    """
    addresses = parse_robot_specs(specs, tuple(r.id for r in scn.robots), scn.name)
    starts = {r.id: (r.x_m, r.y_m, math.radians(r.theta_deg)) for r in scn.robots}
    pool = LinkPool(addresses, starts)
    pool.start(timeout_s, lambda: bool(stop))
    return ArcosRun(scn, seed, ns, pool)
