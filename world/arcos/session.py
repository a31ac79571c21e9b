"""Pure ARCOS server session (one robot): handshake, commands, SIP/CONFIG/SIMSTAT packets.

Behaviour after design/PIONEER.md 3 and 4 (MobileSim 0.9.8 as observed): SYNC0/1/2 echo, OPEN
starts SIPs, VEL/RVEL/VEL2 silently dropped while motors are disabled or an E-stop is being
applied, a disconnect (or CLOSE) stops the robot, disables motors, switches sonar off and resets
odometry while the true pose persists. No I/O: a server feeds packets in and writes replies out.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from typing import ClassVar

from fleetmath import trig
from world.arcos import packet as P
from world.arcos.packet import ArcosError, decode_int_arg, decode_vel2, encode_packet
from world.arcos.sip import ANGLE_CONV_RAD, DIFF_CONV, DIST_CONV_MM, Sip, encode_sip, wrap_pi

NO_ECHO_MM = 5000
HEADING_UNITS = 4096  # SIP heading units per turn


def _cstr(s: str) -> bytes:
    return s.encode("latin-1") + b"\0"


class ServerSession:
    """Pure ARCOS server state: ``handle(id, payload)`` returns the reply packets to send."""

    SYNC_STATES = ("sync0", "sync1", "sync2")

    def __init__(self, name: str = "FakeArcos", robot_class: str = "Pioneer",
                 subclass: str = "p3dx", motors_enabled: bool = False, mobilesim_units: bool = False) -> None:
        """``mobilesim_units``: quantise SIPs like MobileSim (1 degree heading, whole deg/s)."""
        self.ident = (name, robot_class, subclass)
        self.mobilesim_units = mobilesim_units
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
        self.config_values: dict[str, int] = {}  # overrides of CONFIG_DEFAULTS (e.g. the model's limits)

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
        handler = self._COMMANDS.get(pid)
        if handler is None:
            return []  # PULSE, SETV, SETRV (only MOVE/HEAD speeds) and unsupported ids: no-ops
        return handler(self, pid, payload)

    def _cmd_close(self, _pid: int, _payload: bytes) -> list[bytes]:
        self.closed = True
        self.disconnect()
        return []

    def _cmd_enable(self, _pid: int, payload: bytes) -> list[bytes]:
        self.motors_enabled = decode_int_arg(payload) != 0
        if not self.motors_enabled:
            self.cmd_v = self.cmd_w = 0.0
        return []

    def _cmd_motion(self, pid: int, payload: bytes) -> list[bytes]:
        self._motion(pid, decode_int_arg(payload))
        return []

    def _cmd_stop(self, pid: int, _payload: bytes) -> list[bytes]:
        self.cmd_v = self.cmd_w = 0.0
        self.estopped = self.estopped or pid == P.ESTOP
        self.halt_pending = self.halt_pending or pid == P.ESTOP
        return []

    def _cmd_sonar(self, _pid: int, payload: bytes) -> list[bytes]:
        self.sonar_on = decode_int_arg(payload) != 0
        return []

    def _cmd_seto(self, _pid: int, _payload: bytes) -> list[bytes]:
        self.origin = self.true_pose
        return []

    def _cmd_accel(self, pid: int, payload: bytes) -> list[bytes]:
        self._accel(pid, decode_int_arg(payload))
        return []

    def _cmd_config(self, _pid: int, _payload: bytes) -> list[bytes]:
        return [self.config_packet()]

    def _cmd_sim_stat(self, _pid: int, payload: bytes) -> list[bytes]:
        self.sim_stat_mode = decode_int_arg(payload)
        return [self.sim_stat_packet()] if self.sim_stat_mode == 1 else []

    # Command id -> handler (after OPEN). Handlers may raise ArcosError for a bad argument.
    _COMMANDS: ClassVar[dict[int, Callable[[ServerSession, int, bytes], list[bytes]]]] = {
        P.CLOSE: _cmd_close,
        P.ENABLE: _cmd_enable,
        P.VEL: _cmd_motion,
        P.RVEL: _cmd_motion,
        P.VEL2: _cmd_motion,
        P.STOP: _cmd_stop,
        P.ESTOP: _cmd_stop,
        P.SONAR: _cmd_sonar,
        P.SETO: _cmd_seto,
        P.SETA: _cmd_accel,
        P.SETRA: _cmd_accel,
        P.CONFIG: _cmd_config,
        P.SIM_STAT: _cmd_sim_stat,
    }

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
        c, s = trig.cos(th0), trig.sin(th0)
        return c * dx + s * dy, -s * dx + c * dy, wrap_pi(th - th0)

    def _heading_raw(self, th: float) -> int:
        """SIP heading units; MobileSim rounds to whole degrees first, then truncates."""
        if self.mobilesim_units:
            th = math.radians(round(math.degrees(th)))
        raw = int(th / ANGLE_CONV_RAD)
        return (raw + HEADING_UNITS // 2) % HEADING_UNITS - HEADING_UNITS // 2  # -2048..2047

    def make_sip(self, v: float, w: float, stalled: bool, sonar_mm: Sequence[int]) -> bytes:
        """A SIP packet for the current state (MobileSim style: id 0x32, 16-bit x/y, all sonar)."""
        ox, oy, oth = self.odometry()
        w_dps = math.degrees(w)
        rot_x10 = round(w_dps) * 10 if self.mobilesim_units else round(w_dps * 10.0)
        diff = math.radians(rot_x10 / 10.0) / DIFF_CONV
        sonar = tuple((i, max(0, min(0xFFFF, int(r)))) for i, r in enumerate(sonar_mm))
        return encode_sip(Sip(
            x_raw=round(ox * 1000.0 / DIST_CONV_MM) & 0xFFFF,
            y_raw=round(oy * 1000.0 / DIST_CONV_MM) & 0xFFFF,
            th_raw=self._heading_raw(oth),
            left_mm_s=round(v * 1000.0 - diff), right_mm_s=round(v * 1000.0 + diff),
            stall=0x0101 if stalled else 0, flags=int(self.motors_enabled) | (0x1E * self.sonar_on),
            sonar=sonar if self.sonar_on else (), gripper=0, analog=0, digital_in=0xFF,
            digital_out=0xFF, battery_x10=130, charge_state=0,
            rot_vel_x10=rot_x10, fault_flags=0, lat_vel_mm_s=0,
            temperature_c=-127, state_of_charge=0,
        ))

    def config_packet(self) -> bytes:
        """CONFIG (0x20) in the field order of PIONEER.md 4.6, MobileSim-like values."""
        return config_packet(*self.ident, self.config_values)

    def sim_stat_packet(self) -> bytes:
        """SIMSTAT (0x62) with the true pose (mm, mm, 0, deg) as ground truth."""
        x, y, th = self.true_pose or (0.0, 0.0, 0.0)
        body = b"\0\0" + struct.pack("<I3H4i4i", 0, 100, 100, 100, round(x * 1000), round(y * 1000),
                                     0, round(math.degrees(th)), 0, 0, 0, -1)
        return encode_packet(P.SIMSTAT_PACKET, body)




CONFIG_DEFAULTS: dict[str, int] = {
    "rot_vel_max": 100, "trans_vel_max": 1000, "rot_accel": 100, "rot_decel": 100, "trans_accel": 300,
    "trans_decel": 600, "sip_cycle_ms": 100, "watchdog_ms": 2000,
}


def config_packet(name: str, robot_class: str, subclass: str, values: dict[str, int] | None = None) -> bytes:
    """A complete CONFIG packet (PIONEER.md 4.6); ``values`` override CONFIG_DEFAULTS (deg, mm, ms)."""
    v = {**CONFIG_DEFAULTS, **(values or {})}

    def h(*xs: int) -> bytes:  # int16 fields
        return struct.pack(f"<{len(xs)}h", *xs)

    def b(*xs: int) -> bytes:  # byte fields
        return bytes(xs)

    parts = [
        _cstr(robot_class), _cstr(subclass), _cstr("SIM"), b(0), h(9999, 9999, 9999, 9999, 400),
        _cstr(name), b(v["sip_cycle_ms"], 0, 0), h(0, 1), b(1), h(0, 0, v["watchdog_ms"]), b(0),
        h(0, 0, 0, 0),  # stall PWM, stall idle, joyvel, joyrvel
        h(v["rot_vel_max"], v["trans_vel_max"], v["rot_accel"], v["rot_decel"], 40, 20, 0,
          v["trans_accel"], v["trans_decel"], 40, 30, 0),
        b(5, 5, 0, 40, 0, 0), h(0), b(0, 0), h(0, 0), _cstr("S.0"), h(0, 0), b(0),
        h(0, 0, 0, 0, 0), h(0),  # lateral tops and current values, charge threshold
    ]
    return encode_packet(P.CONFIG_PACKET, b"".join(parts))
