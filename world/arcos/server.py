"""A protocol-faithful fake ARCOS robot (one robot): pure session state machine plus a loopback server.

Behaviour follows design/PIONEER.md 3 and 4: SYNC0/1/2 echo, OPEN starts SIPs every ``cycle_s``,
VEL/RVEL silently dropped while motors are disabled, a disconnect (or CLOSE) stops the robot,
disables motors, switches sonar off and resets odometry while the true pose persists.
The motion model is pluggable: ``step(v_mps, w_radps, dt) -> (x_m, y_m, th_rad, stalled, sonar_mm)``.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from typing import Callable, Sequence

from world.arcos import packet as P
from world.arcos.client import SocketTransport, Transport
from world.arcos.packet import ArcosError, PacketReader, decode_int_arg, decode_vel2, encode_packet
from world.arcos.sip import ANGLE_CONV_RAD, DIFF_CONV, DIST_CONV_MM, Sip, encode_sip, wrap_pi

StepFn = Callable[[float, float, float], tuple[float, float, float, bool, Sequence[int]]]
NO_ECHO_MM = 5000


class DiffDriveModel:
    """Default motion model: accel-limited unicycle in free space (MobileSim p3dx limits), no echoes."""

    def __init__(self, v_max: float = 1.0, w_max: float = math.radians(100.0)) -> None:
        self.v_max, self.w_max = v_max, w_max
        self.limits = {"accel": 0.3, "decel": 0.6, "rot_accel": 1.74, "rot_decel": 1.74}
        self.x = self.y = self.th = self.v = self.w = 0.0

    def halt(self) -> None:
        """E-stop: zero velocity at once (maximum deceleration)."""
        self.v = self.w = 0.0

    def set_limits(self, limits: dict[str, float]) -> None:
        """Accelerations from SETA/SETRA (m/s^2, rad/s^2)."""
        self.limits.update(limits)

    @staticmethod
    def _ramp(cur: float, target: float, up: float, down: float, dt: float) -> float:
        rate = up if abs(target) > abs(cur) and target * cur >= 0 else down
        return cur + max(-rate * dt, min(rate * dt, target - cur))

    def __call__(self, v: float, w: float, dt: float) -> tuple[float, float, float, bool, list[int]]:
        lim = self.limits
        v = max(-self.v_max, min(self.v_max, v))
        w = max(-self.w_max, min(self.w_max, w))
        self.v = self._ramp(self.v, v, lim["accel"], lim["decel"], dt)
        self.w = self._ramp(self.w, w, lim["rot_accel"], lim["rot_decel"], dt)
        self.x += self.v * math.cos(self.th) * dt
        self.y += self.v * math.sin(self.th) * dt
        self.th = wrap_pi(self.th + self.w * dt)
        return self.x, self.y, self.th, False, [NO_ECHO_MM] * 16


def _cstr(s: str) -> bytes:
    return s.encode("latin-1") + b"\0"


class ServerSession:
    """Pure ARCOS server state: ``handle(id, payload)`` returns the reply packets to send."""

    SYNC_STATES = ("sync0", "sync1", "sync2")

    def __init__(self, name: str = "FakeArcos", robot_class: str = "Pioneer",
                 subclass: str = "p3dx", motors_enabled: bool = False) -> None:
        self.ident = (name, robot_class, subclass)
        self.state = "sync0"  # sync0 -> sync1 -> sync2 -> synced (await OPEN) -> open
        self.motors_enabled = motors_enabled
        self.sonar_on = False
        self.estopped = False
        self.halt_pending = False  # an ESTOP for the motion model (``halt()`` hook) to apply
        self.closed = False  # set by CLOSE; the transport wrapper may drop the link
        self.cmd_v = self.cmd_w = 0.0
        self.limits: dict[str, float] = {}
        self.true_pose: tuple[float, float, float] | None = None  # None until the first step
        self.origin: tuple[float, float, float] | None = None  # odometry frame; None = first pose
        self.sim_stat_mode = 0
        self.received: list[int] = []  # command ids seen (for tests)

    @property
    def streaming(self) -> bool:
        """True while SIPs are sent (after OPEN)."""
        return self.state == "open"

    def disconnect(self) -> None:
        """Like MobileSim: stop, disable motors, sonar off, odometry reset; back to awaiting SYNC0."""
        self.state = "sync0"
        self.cmd_v = self.cmd_w = 0.0
        self.motors_enabled = self.sonar_on = False
        self.sim_stat_mode = 0
        self.origin = self.true_pose

    def handle(self, pid: int, payload: bytes) -> list[bytes]:
        """Process one client packet; returns reply packets (possibly none)."""
        self.received.append(pid)
        if self.state in self.SYNC_STATES:
            return self._handle_sync(pid)
        if self.state == "synced":
            if pid == P.OPEN:
                self.state, self.sonar_on = "open", True
            elif pid == P.CLOSE:
                self.state = "sync0"
            elif pid == P.SYNC0:
                return self._handle_sync(pid)
            return []
        try:
            return self._command(pid, payload)
        except ArcosError:  # missing or malformed argument: ignored, like an unknown command
            return []

    def _handle_sync(self, pid: int) -> list[bytes]:
        want = self.SYNC_STATES.index(self.state)
        if pid != want and pid != P.SYNC0:
            self.state = "sync0"
            return []
        self.state = "sync1" if pid == P.SYNC0 else ("sync2" if pid == P.SYNC1 else "synced")
        if pid == P.SYNC2:
            return [encode_packet(P.SYNC2, b"".join(_cstr(s) for s in self.ident))]
        return [encode_packet(pid)]

    def _command(self, pid: int, payload: bytes) -> list[bytes]:
        arg = (lambda: decode_int_arg(payload))
        if pid == P.CLOSE:
            self.closed = True
            self.disconnect()
        elif pid == P.ENABLE:
            self.motors_enabled = arg() != 0
            if not self.motors_enabled:
                self.cmd_v = self.cmd_w = 0.0
        elif pid in (P.VEL, P.RVEL, P.VEL2):
            self._motion(pid, arg())
        elif pid in (P.STOP, P.ESTOP):
            self.cmd_v = self.cmd_w = 0.0
            self.estopped = self.estopped or pid == P.ESTOP
            self.halt_pending = self.halt_pending or pid == P.ESTOP
        elif pid == P.SONAR:
            self.sonar_on = arg() != 0
        elif pid == P.SETO:
            self.origin = self.true_pose
        elif pid in (P.SETA, P.SETRA):
            self._accel(pid, arg())
        elif pid == P.CONFIG:
            return [self.config_packet()]
        elif pid == P.SIM_STAT:
            self.sim_stat_mode = arg()
            return [self.sim_stat_packet()] if self.sim_stat_mode == 1 else []
        return []  # PULSE, SETV, SETRV (only MOVE/HEAD speeds) and unsupported ids: no-ops

    def _motion(self, pid: int, value: int) -> None:
        if not self.motors_enabled or self.estopped:
            return  # silently dropped, not queued
        if pid == P.VEL:
            self.cmd_v = value / 1000.0
        elif pid == P.RVEL:
            self.cmd_w = math.radians(value)
        else:
            left, right = (b * P.VEL2_DIVISOR_MM_S for b in decode_vel2(value))
            self.cmd_v = (left + right) / 2000.0
            self.cmd_w = (right - left) / 2.0 * DIFF_CONV

    def _accel(self, pid: int, value: int) -> None:
        if value == 0:
            return
        if pid == P.SETA:
            self.limits["accel" if value > 0 else "decel"] = abs(value) / 1000.0
        else:
            self.limits["rot_accel" if value > 0 else "rot_decel"] = math.radians(abs(value))

    def observe(self, pose: tuple[float, float, float], v: float, w: float) -> None:
        """Record the true pose and actual velocities after a model step (clears E-stop once still)."""
        self.true_pose = pose
        if self.origin is None:
            self.origin = pose
        if self.estopped and abs(v) < 1e-3 and abs(w) < 1e-3:
            self.estopped = False

    def odometry(self) -> tuple[float, float, float]:
        """Odometric pose (m, m, rad): the true pose in the frame of the last reset."""
        zero = (0.0, 0.0, 0.0)
        (x, y, th), (x0, y0, th0) = self.true_pose or zero, self.origin or self.true_pose or zero
        dx, dy = x - x0, y - y0
        c, s = math.cos(th0), math.sin(th0)
        return c * dx + s * dy, -s * dx + c * dy, wrap_pi(th - th0)

    def make_sip(self, v: float, w: float, stalled: bool, sonar_mm: Sequence[int]) -> bytes:
        """A SIP packet for the current state (MobileSim style: id 0x32, 16-bit x/y, all sonar)."""
        ox, oy, oth = self.odometry()
        diff = w / DIFF_CONV
        sonar = tuple((i, max(0, min(0xFFFF, int(r)))) for i, r in enumerate(sonar_mm))
        return encode_sip(Sip(
            x_raw=round(ox * 1000.0 / DIST_CONV_MM) & 0xFFFF,
            y_raw=round(oy * 1000.0 / DIST_CONV_MM) & 0xFFFF,
            th_raw=max(-2048, min(2047, int(oth / ANGLE_CONV_RAD))),
            left_mm_s=round(v * 1000.0 - diff), right_mm_s=round(v * 1000.0 + diff),
            stall=0x0101 if stalled else 0, flags=int(self.motors_enabled) | (0x1E * self.sonar_on),
            sonar=sonar if self.sonar_on else (), gripper=0, analog=0, digital_in=0xFF,
            digital_out=0xFF, battery_x10=130, charge_state=0,
            rot_vel_x10=round(math.degrees(w) * 10.0), fault_flags=0, lat_vel_mm_s=0,
            temperature_c=-127, state_of_charge=0,
        ))

    def config_packet(self) -> bytes:
        """Minimal CONFIG (0x20): class, subclass, serial, a byte, 4 tops, PWMMax, name, SIP cycle."""
        name, cls, sub = self.ident
        body = _cstr(cls) + _cstr(sub) + _cstr("SIM") + struct.pack("<B5h", 0, 9999, 9999, 9999,
                                                                     9999, 400)
        return encode_packet(P.CONFIG_PACKET, body + _cstr(name) + bytes([100]))

    def sim_stat_packet(self) -> bytes:
        """SIMSTAT (0x62) with the true pose (mm, mm, 0, deg) as ground truth."""
        x, y, th = self.true_pose or (0.0, 0.0, 0.0)
        body = b"\0\0" + struct.pack("<I3H4i4i", 0, 100, 100, 100, round(x * 1000), round(y * 1000),
                                     0, round(math.degrees(th)), 0, 0, 0, -1)
        return encode_packet(P.SIMSTAT_PACKET, body)


class ArcosServer:
    """Fake robot on 127.0.0.1 (port 0 = any; see ``port``), or on any Transport via ``serve``."""

    def __init__(self, port: int = 0, *, cycle_s: float = 0.1, step: StepFn | None = None,
                 session: ServerSession | None = None, drop_on_close: bool = True) -> None:
        self.requested_port, self.cycle_s = port, cycle_s
        self.step: StepFn = step if step is not None else DiffDriveModel()
        self.session = session if session is not None else ServerSession()
        self.drop_on_close = drop_on_close
        self.port: int | None = None
        self.sips_sent = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._listener: socket.socket | None = None

    def start(self) -> int:
        """Listen on 127.0.0.1 and serve one client at a time in a thread; returns the port."""
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind(("127.0.0.1", self.requested_port))
            listener.listen(1)
            listener.settimeout(0.05)
            self.port = listener.getsockname()[1]
        except OSError:
            listener.close()
            raise
        self._listener = listener
        self._spawn(self._accept_loop)
        return self.port

    def serve_in_thread(self, transport: Transport) -> threading.Thread:
        """Serve an existing transport (e.g. a pty master) in a daemon thread."""
        return self._spawn(self.serve, transport)

    def _spawn(self, fn: Callable[..., None], *args: object) -> threading.Thread:
        t = threading.Thread(target=fn, args=args, daemon=True, name="arcos-server")
        self._threads.append(t)
        t.start()
        return t

    def _accept_loop(self) -> None:
        assert self._listener is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            transport = SocketTransport(conn)
            try:
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                transport.close()
                continue
            self.serve(transport)  # closes the transport when the session ends

    def serve(self, transport: Transport) -> None:
        """Run the session on ``transport`` until it closes, CLOSE (if ``drop_on_close``) or stop()."""
        reader, next_t = PacketReader(), time.monotonic() + self.cycle_s
        try:
            while not self._stop.is_set():
                data = transport.read(min(0.05, max(0.0, next_t - time.monotonic())))
                for pid, payload in reader.feed(data):
                    for reply in self.session.handle(pid, payload):
                        transport.write(reply)
                if self.session.closed and self.drop_on_close:
                    break
                self.session.closed = False
                now = time.monotonic()
                if now >= next_t:
                    self._cycle(transport)
                    next_t = max(next_t + self.cycle_s, now)
        except ArcosError:
            pass  # peer went away
        finally:
            self.session.disconnect()
            self.session.closed = False
            transport.close()

    def _cycle(self, transport: Transport) -> None:
        s = self.session
        if hasattr(self.step, "set_limits") and s.limits:
            self.step.set_limits(s.limits)  # type: ignore[attr-defined]
        if s.halt_pending and hasattr(self.step, "halt"):
            self.step.halt()  # type: ignore[attr-defined]
        s.halt_pending = False
        x, y, th, stalled, sonar = self.step(s.cmd_v, s.cmd_w, self.cycle_s)
        x0, y0, th0 = s.true_pose or (x, y, th)
        v = ((x - x0) * math.cos(th0) + (y - y0) * math.sin(th0)) / self.cycle_s
        w = wrap_pi(th - th0) / self.cycle_s
        s.observe((x, y, th), v, w)
        if s.streaming:
            transport.write(s.make_sip(v, w, stalled, sonar))
            self.sips_sent += 1
            if s.sim_stat_mode == 2:
                transport.write(s.sim_stat_packet())

    def stop(self) -> None:
        """Stop serving, close the listener and join the threads."""
        self._stop.set()
        # Join first (every loop wakes within 0.05 s), so no thread is still inside accept() or
        # serving a transport when the listener is closed; serve() closes its own transport.
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads = [t for t in self._threads if t.is_alive()]
        if self._listener is not None:
            self._listener.close()
            self._listener = None

    def __enter__(self) -> ArcosServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
