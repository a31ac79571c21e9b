"""ARCOS client: ``ArcosLink`` (handshake, commands, SIPs) over any byte transport.

Handshake and sending rules follow design/PIONEER.md 4.3; the retry and keep-alive policies are
pure enough to test with short timeouts and explicit times. The transports live in
arcos/transport.py and are re-exported here.
"""

from __future__ import annotations

import math
import struct
import time
from collections import deque
from collections.abc import Callable
from typing import NamedTuple

from arcos import packet as P
from arcos.packet import ArcosError, PacketReader, encode_command
from arcos.sip import OdometryUnwrapper, Sip, decode_sip
from arcos.transport import FdTransport, SerialTransport, SocketTransport, Transport

__all__ = ["ArcosLink", "FdTransport", "KeepAlive", "RobotId", "SerialTransport", "SocketTransport", "Transport"]

MAX_VEL_MM_S = 2200  # P3-DX absolute MaxVelocity (docs/PIONEER.md 5)
MAX_RVEL_DPS = 500  # P3-DX absolute MaxRVelocity


class RobotId(NamedTuple):
    """The three strings of the SYNC2 reply."""

    name: str
    robot_class: str
    subclass: str


class KeepAlive:
    """ARIA's state-reflection rule with explicit times: re-send VEL/RVEL or PULSE every period."""

    def __init__(self, period_s: float = 0.5) -> None:
        self.period_s = period_s
        self.last_send_s: float | None = None
        self.velocity: tuple[int, int] | None = None  # last (VEL mm/s, RVEL deg/s) commanded

    def sent(self, now_s: float) -> None:
        """Record that a command went out at ``now_s``."""
        self.last_send_s = now_s

    def due(self, now_s: float) -> str | None:
        """"velocity", "pulse" or None: what to send at ``now_s``."""
        if self.last_send_s is not None and now_s - self.last_send_s < self.period_s:
            return None
        return "pulse" if self.velocity is None else "velocity"


def parse_sync2(payload: bytes) -> RobotId:
    """Name, class, subclass from the NUL-terminated strings of a SYNC2 reply (missing -> "")."""
    parts = [p.decode("latin-1") for p in bytes(payload).split(b"\0")] + ["", "", ""]
    return RobotId(parts[0], parts[1], parts[2])


def parse_simstat_pose(payload: bytes) -> tuple[float, float, float] | None:
    """True pose (m, m, rad) of a SIMSTAT packet (docs/PIONEER.md 4.6): two strings, uint32 flags,
    3 x uint16 intervals, then int32 x, y, z [mm] and th [deg]; None if it is too short."""
    try:
        end = payload.index(b"\0", payload.index(b"\0") + 1) + 1
        x, y, _z, th = struct.unpack_from("<4i", payload, end + 4 + 6)
    except (ValueError, struct.error):
        return None
    return x / 1000.0, y / 1000.0, math.radians(th)


class ArcosLink:
    """One client session with an ARCOS robot (real P3-DX, MobileSim or ArcosServer)."""

    def __init__(self, transport: Transport, *, sync_timeout_s: float = 1.0, max_tries: int = 50,
                 max_no_reply: int = 8, dislodge_after: int = 4, drain_s: float = 0.2,
                 keepalive_s: float = 0.5, clock: Callable[[], float] = time.monotonic) -> None:
        """Timeouts in seconds; ``clock`` is only used when a method gets no explicit ``now_s``."""
        self.transport = transport
        self.sync_timeout_s, self.max_tries, self.drain_s = sync_timeout_s, max_tries, drain_s
        self.max_no_reply, self.dislodge_after = max_no_reply, dislodge_after
        self.clock = clock
        self.reader = PacketReader()
        self.odometry = OdometryUnwrapper()
        self.keepalive = KeepAlive(keepalive_s)
        self.other: deque[tuple[int, bytes]] = deque(maxlen=256)  # non-SIP packets after connect
        self.robot: RobotId | None = None
        self.bad_sips = 0
        self.tries = 0
        self.poses: list[tuple[float, float, float]] = []  # odometry after each SIP of the last poll
        self.truths: list[tuple[float, float, float] | None] = []  # true pose sent with each SIP (SIM_STAT 2)
        self._truth: tuple[float, float, float] | None = None  # the last SIMSTAT's pose, not yet paired
        self._queue: deque[tuple[int, bytes]] = deque()

    def send(self, cmd: int, arg: int | bytes | str | None = None, now_s: float | None = None) -> None:
        """Send one command and note the time for the keep-alive rule."""
        self.transport.write(encode_command(cmd, arg))
        self.keepalive.sent(self.clock() if now_s is None else now_s)

    def _next_packet(self, timeout: float) -> tuple[int, bytes] | None:
        deadline = self.clock() + timeout
        while not self._queue:
            remaining = deadline - self.clock()
            if remaining <= 0:
                return None
            self._queue.extend(self.reader.feed(self.transport.read(remaining)))
        return self._queue.popleft()

    def _drain(self) -> None:
        deadline = self.clock() + self.drain_s
        while (remaining := deadline - self.clock()) > 0:
            self.transport.read(remaining)
        self.reader.reset()
        self._queue.clear()

    def connect(self) -> RobotId:
        """SYNC0/1/2 with ARIA's retry rules, then OPEN 1, ENABLE 1, SONAR 1.

        Raises:
            ArcosError: ``max_no_reply`` consecutive silent tries, ``max_tries`` tries, or a lost link.
        """
        step, no_reply = 0, 0
        for tries in range(1, self.max_tries + 1):
            self.tries = tries
            self.send(step)  # SYNC0/1/2 are the bare commands 0/1/2
            pkt = self._next_packet(self.sync_timeout_s)
            if pkt is None:
                no_reply += 1
                if no_reply >= self.max_no_reply:
                    raise ArcosError(f"no SYNC reply after {no_reply} consecutive tries")
                if no_reply == self.dislodge_after:
                    self.send(P.OPEN)  # "to dislodge" a robot stuck in a half-open state
                step = 0
                continue
            no_reply = 0
            pid, payload = pkt
            if pid in P.SIP_IDS:  # a session is still open: close it and start over
                self.send(P.CLOSE)
                self._drain()
                step = 0
            elif pid == P.ERROR_PACKET:
                self._drain()
                step = 0
            elif pid != step:
                step = 0
            elif step < P.SYNC2:
                step += 1
            else:
                return self._open(parse_sync2(payload))
        raise ArcosError(f"no ARCOS handshake after {self.max_tries} tries")

    def _open(self, robot: RobotId) -> RobotId:
        self.send(P.OPEN, 1)
        self.send(P.ENABLE, 1)
        self.send(P.SONAR, 1)
        self.robot = robot
        self.odometry.reset()
        self.keepalive.velocity = None
        return robot

    def send_velocity(self, v_mps: float, w_radps: float, now_s: float | None = None) -> tuple[int, int]:
        """VEL (mm/s) and RVEL (deg/s, + = CCW) as rounded ints, clamped to the P3-DX absolute maxima.

        Returns the (VEL, RVEL) ints sent. Raises ValueError on a non-finite input.
        """
        if not (math.isfinite(v_mps) and math.isfinite(w_radps)):
            raise ValueError(f"non-finite velocity command ({v_mps}, {w_radps})")
        vel = max(-MAX_VEL_MM_S, min(MAX_VEL_MM_S, round(v_mps * 1000.0)))
        rvel = max(-MAX_RVEL_DPS, min(MAX_RVEL_DPS, round(math.degrees(w_radps))))
        self._send_vel(vel, rvel, now_s)
        return vel, rvel

    def _send_vel(self, vel: int, rvel: int, now_s: float | None) -> None:
        self.transport.write(encode_command(P.VEL, vel) + encode_command(P.RVEL, rvel))
        self.keepalive.velocity = (vel, rvel)
        self.keepalive.sent(self.clock() if now_s is None else now_s)

    def pulse(self, now_s: float | None = None) -> None:
        """Keep-alive PULSE."""
        self.send(P.PULSE, None, now_s)

    def stop(self, now_s: float | None = None) -> None:
        """STOP (normal deceleration); the keep-alive then re-sends VEL 0 / RVEL 0."""
        self.send(P.STOP, None, now_s)
        self.keepalive.velocity = (0, 0)

    def hold(self, now_s: float | None = None) -> None:
        """VEL 0 and RVEL 0 now; afterwards only PULSEs keep the session (and the watchdog) alive."""
        self._send_vel(0, 0, now_s)
        self.keepalive.velocity = None

    def tick(self, now_s: float) -> str | None:
        """Apply the 500 ms keep-alive rule at ``now_s``; returns "velocity", "pulse" or None."""
        what = self.keepalive.due(now_s)
        if what == "velocity" and self.keepalive.velocity is not None:
            self._send_vel(*self.keepalive.velocity, now_s)
        elif what == "pulse":
            self.pulse(now_s)
        return what

    def poll(self, timeout: float) -> list[Sip]:
        """SIPs received within ``timeout`` s (returns early once data arrived); odometry updated.

        ``poses`` then holds the odometric pose (m, m, rad) after each returned SIP, ``truths`` the
        true pose of the SIMSTAT that came before it (MobileSim streams one before every SIP after
        ``SIM_STAT 2``), or None. Undecodable SIPs are counted in ``bad_sips``; other packets go to
        ``other``.
        """
        self.poses, self.truths = [], []
        packets = list(self._queue)
        self._queue.clear()
        data = self.transport.read(0.0 if packets else timeout)
        packets.extend(self.reader.feed(data))
        for _ in range(64):  # drain what is already there, bounded against a flood
            if not data:
                break
            data = self.transport.read(0.0)
            packets.extend(self.reader.feed(data))
        sips: list[Sip] = []
        for pid, payload in packets:
            if pid == P.SIMSTAT_PACKET:
                self._truth = parse_simstat_pose(payload)
                continue
            if pid not in P.SIP_IDS:
                self.other.append((pid, payload))
                continue
            try:
                sip = decode_sip(payload, pid)
            except ArcosError:
                self.bad_sips += 1
                continue
            self.poses.append(self.odometry.update(sip))
            self.truths.append(self._truth)
            self._truth = None
            sips.append(sip)
        return sips

    def set_sim_pose(self, x_m: float, y_m: float, theta_rad: float) -> None:
        """MobileSim only: SIM_SET_POSE, move the true pose to (mm, mm, whole deg); odometry goes on."""
        args = b"\x00" + struct.pack("<3i", round(x_m * 1000.0), round(y_m * 1000.0), round(math.degrees(theta_rad)))
        self.send(P.SIM_SET_POSE, args)

    def sim_stat(self, timeout_s: float = 1.0) -> tuple[float, float, float] | None:
        """MobileSim only: SIM_STAT 1, then wait for the SIMSTAT packet; returns its true pose
        (m, m, rad), or None if none came within ``timeout_s``. SIPs read meanwhile stay queued
        for ``poll``."""
        self.send(P.SIM_STAT, 1)
        deadline = self.clock() + timeout_s
        held: list[tuple[int, bytes]] = []
        pose = None
        while pose is None and (remaining := deadline - self.clock()) > 0:
            pkt = self._next_packet(remaining)
            if pkt is None:
                break
            if pkt[0] == P.SIMSTAT_PACKET:
                pose = parse_simstat_pose(pkt[1])
            else:
                held.append(pkt)
        self._queue.extendleft(reversed(held))
        return pose

    def close(self) -> None:
        """E-STOP then CLOSE (best effort), then release the transport."""
        try:
            self.transport.write(encode_command(P.ESTOP) + encode_command(P.CLOSE))
        except ArcosError:
            pass
        finally:
            self.transport.close()
            self.robot = None

    def __enter__(self) -> ArcosLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
