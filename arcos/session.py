"""Pure ARCOS server session (one robot): handshake, commands, SIP/CONFIG/SIMSTAT packets.

Behaviour after design/PIONEER.md 3 and 4 (MobileSim 0.9.8 as observed and as its sources read):
SYNC0/1/2 echo, OPEN starts SIPs, motion commands silently dropped while motors are disabled or an
E-stop is being applied, a disconnect (or CLOSE) stops the robot, disables motors, switches sonar
off and resets odometry while the true pose persists.

Motion commands (docs/PIONEER.md 4.4), as MobileSim's Stage position model runs them: VEL, RVEL,
ROTATE (= RVEL) and VEL2 set velocities; MOVE drives a distance at (remaining distance) x the
SETV speed, done within 5 mm; HEAD turns to an odometric heading and DHEAD by an angle, at
min(error, SETRV speed) rad/s (at least 0.007), done within 0.0003 rad; VEL ends a MOVE, RVEL a
HEAD, STOP and E-STOP both. SETA/SETRA (+ accel, - decel) change the model's accelerations
(``limits``), SETV/SETRV the MOVE/HEAD speeds; CONFIG reports the current values, as MobileSim's
session settings. ``velocity_command()`` is what the motion model is asked to do each cycle.
SIM_SET_POSE moves the true pose and leaves odometry as it was. No I/O: a server feeds packets
in and writes replies out.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from typing import ClassVar

from arcos import packet as P
from arcos.packet import ArcosError, decode_int_arg, decode_vel2, encode_packet
from arcos.sip import ANGLE_CONV_RAD, DIFF_CONV, DIST_CONV_MM, Sip, encode_sip
from fleetmath import trig
from fleetmath.angles import wrap
from fleetmath.drive import VelocityCommand

NO_ECHO_MM = 5000
HEADING_UNITS = 4096  # SIP heading units per turn
MOVE_DONE_M = 0.005  # Stage position model: a MOVE is done within 5 mm
HEAD_DONE_RAD = 0.0003  # a HEAD/DHEAD is done within 0.0003 rad
HEAD_MIN_RADPS = 0.007  # and never turns slower than this while active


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
        self.belief: tuple[float, float, float] | None = None  # an odometry model's pose (None: the true pose)
        self.odom_error = (0.0, 0.0, 0.0)  # the odometry errors in force (proportions), for SIMSTAT
        self.sim_stat_mode = 0
        self.received: list[int] = []  # command ids seen (for tests)
        self.config_values: dict[str, int] = {}  # overrides of CONFIG_DEFAULTS (e.g. the model's limits)
        self.move_target_m: float | None = None  # MOVE in progress: signed distance [m]
        self.move_progress_m = 0.0  # distance travelled since the MOVE [m]
        self.head_target_rad: float | None = None  # HEAD/DHEAD in progress: odometric heading [rad]
        self.set_pose: tuple[float, float, float] | None = None  # SIM_SET_POSE to apply (m, m, rad)
        self.true_heading_deg = 0.0  # unwrapped true heading for SIMSTAT (Stage's yaw is not wrapped)

    @property
    def streaming(self) -> bool:
        """True while SIPs are sent (after OPEN)."""
        return self.state == "open"

    def disconnect(self) -> None:
        """Like MobileSim: stop, disable motors, sonar off, odometry reset; back to awaiting SYNC0."""
        self.state = "sync0"
        self.cmd_v = self.cmd_w = 0.0
        self.move_target_m = self.head_target_rad = None
        self.estopped = False  # an E-stop belongs to its session (the robot is stopped anyway)
        self.motors_enabled = self.sonar_on = False
        self.sim_stat_mode = 0
        self.origin = self._integrated()

    def _integrated(self) -> tuple[float, float, float] | None:
        """The pose the odometry integrates: the odometry model's, or the true pose without one."""
        return self.belief if self.belief is not None else self.true_pose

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
            self.move_target_m = self.head_target_rad = None
        return []

    def _cmd_motion(self, pid: int, payload: bytes) -> list[bytes]:
        self._motion(pid, decode_int_arg(payload))
        return []

    def _cmd_stop(self, pid: int, _payload: bytes) -> list[bytes]:
        if self.estopped and pid == P.STOP:
            return []  # MobileSim: STOP is ignored while an E-stop is in progress
        self.cmd_v = self.cmd_w = 0.0
        self.move_target_m = self.head_target_rad = None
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

    def _cmd_speed(self, pid: int, payload: bytes) -> list[bytes]:
        value = abs(decode_int_arg(payload))  # MobileSim reads the magnitude
        self.config_values = {**self.config_values, ("trans_vel_max" if pid == P.SETV else "rot_vel_max"): value}
        return []

    def _cmd_set_pose(self, _pid: int, payload: bytes) -> list[bytes]:
        if len(payload) < 13:
            raise ArcosError("SIM_SET_POSE needs a type byte and three int32")
        x, y, th = struct.unpack_from("<3i", payload, 1)
        self.set_pose = (x / 1000.0, y / 1000.0, math.radians(th))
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
        P.ROTATE: _cmd_motion,
        P.VEL2: _cmd_motion,
        P.MOVE: _cmd_motion,
        P.HEAD: _cmd_motion,
        P.DHEAD: _cmd_motion,
        P.SETV: _cmd_speed,
        P.SETRV: _cmd_speed,
        P.SIM_SET_POSE: _cmd_set_pose,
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
        if pid in (P.VEL, P.MOVE, P.VEL2):
            self.move_target_m = None
        if pid in (P.RVEL, P.ROTATE, P.HEAD, P.DHEAD, P.VEL2):
            self.head_target_rad = None
        if pid == P.VEL:
            self.cmd_v = value / 1000.0
        elif pid in (P.RVEL, P.ROTATE):
            self.cmd_w = math.radians(value)
        elif pid == P.MOVE:
            self.cmd_v, self.move_target_m, self.move_progress_m = 0.0, value / 1000.0, 0.0
        elif pid == P.HEAD:
            self.cmd_w, self.head_target_rad = 0.0, wrap(math.radians(value))
        elif pid == P.DHEAD:
            self.cmd_w, self.head_target_rad = 0.0, wrap(self.odometry()[2] + math.radians(value))
        else:
            left, right = (b * P.VEL2_DIVISOR_MM_S for b in decode_vel2(value))
            self.cmd_v = (left + right) / 2000.0
            self.cmd_w = (right - left) / 2.0 * DIFF_CONV

    def _setting(self, key: str) -> int:
        return self.config_values.get(key, CONFIG_DEFAULTS[key])

    def velocity_command(self) -> VelocityCommand:
        """The (v [m/s], w [rad/s]) the robot is asked for this cycle: VEL/RVEL, or MOVE/HEAD control."""
        v, w = self.cmd_v, self.cmd_w
        if self.move_target_m is not None:
            togo = abs(self.move_target_m) - self.move_progress_m
            if togo <= MOVE_DONE_M:
                self.move_target_m, v = None, 0.0
            else:
                v = math.copysign(togo * self._setting("trans_vel_max") / 1000.0, self.move_target_m)
        if self.head_target_rad is not None:
            err = wrap(self.head_target_rad - self.odometry()[2])
            if abs(err) <= HEAD_DONE_RAD:
                self.head_target_rad, w = None, 0.0
            else:
                top = math.radians(self._setting("rot_vel_max"))
                w = math.copysign(max(HEAD_MIN_RADPS, min(abs(err), top)), err)
        return VelocityCommand(v, w)

    def _accel(self, pid: int, value: int) -> None:
        if value == 0:
            return
        if pid == P.SETA:
            self.limits["accel" if value > 0 else "decel"] = abs(value) / 1000.0
            key = "trans_accel" if value > 0 else "trans_decel"
        else:
            self.limits["rot_accel" if value > 0 else "rot_decel"] = math.radians(abs(value))
            key = "rot_accel" if value > 0 else "rot_decel"
        self.config_values = {**self.config_values, key: abs(value)}

    def observe(self, pose: tuple[float, float, float], v: float, w: float,
                belief: tuple[float, float, float] | None = None,
                odom_error: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Record the true pose and actual velocities after a model step (clears E-stop once still).

        ``belief``: the pose an odometry error model integrated (world/odometry.py), from which the
        SIP's odometry is then taken; ``odom_error``: its errors in force, reported in SIMSTAT.
        """
        self.belief, self.odom_error = belief, odom_error
        if self.true_pose is not None:
            self.move_progress_m += math.hypot(pose[0] - self.true_pose[0], pose[1] - self.true_pose[1])
            self.true_heading_deg += math.degrees(wrap(pose[2] - self.true_pose[2]))
        else:
            self.true_heading_deg = math.degrees(pose[2])
        self.true_pose = pose
        if self.origin is None:
            self.origin = self._integrated()
        if self.estopped and abs(v) < 1e-3 and abs(w) < 1e-3:
            self.estopped = False

    def odometry(self) -> tuple[float, float, float]:
        """Odometric pose (m, m, rad): the integrated pose (true, or the odometry model's) in the
        frame of the last reset."""
        zero = (0.0, 0.0, 0.0)
        base = self._integrated()
        (x, y, th), (x0, y0, th0) = base or zero, self.origin or base or zero
        dx, dy = x - x0, y - y0
        c, s = trig.cos(th0), trig.sin(th0)
        return c * dx + s * dy, -s * dx + c * dy, wrap(th - th0)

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
        """CONFIG (0x20) in the field order of docs/PIONEER.md 4.6, MobileSim-like values."""
        return config_packet(*self.ident, self.config_values)

    def moved_to(self, pose: tuple[float, float, float]) -> None:
        """The true pose was set (SIM_SET_POSE): odometry goes on from where it was."""
        if self.belief is not None:  # the model's pose did not jump: the frame stays
            self.true_pose, self.true_heading_deg = pose, math.degrees(pose[2])
            return
        ox, oy, oth = self.odometry()
        th0 = wrap(pose[2] - oth)
        c, s = trig.cos(th0), trig.sin(th0)
        self.origin = (pose[0] - (c * ox - s * oy), pose[1] - (s * ox + c * oy), th0)
        self.true_pose = pose
        self.true_heading_deg = math.degrees(pose[2])

    def sim_stat_packet(self) -> bytes:
        """SIMSTAT (0x62) as MobileSim 0.9.8 sends it: two empty strings, flags, sim/real/last interval
        (ms), true pose (mm, mm, 0, whole deg, not wrapped), lat/lon/alt/DOP (0, 0, 0, -1: no
        georeference), odometry error x/y/th (0: none; as MobileSim scales them: x and y x 1e10,
        th in degrees x 1e7, i.e. 0.0075 reads 75000000, 75000000, 4297183). 56 argument bytes, 62
        with the frame."""
        x, y, _ = self.true_pose or (0.0, 0.0, 0.0)
        ex, ey, eth = self.odom_error
        errs = [max(-2**31, min(2**31 - 1, int(e))) for e in (ex * 1e10, ey * 1e10, math.degrees(eth) * 1e7)]
        body = b"\0\0" + struct.pack("<I3H4i4i3i", 0, 100, 100, 100, int(x * 1000.0), int(y * 1000.0),
                                     0, round(self.true_heading_deg), 0, 0, 0, -1, *errs)
        return encode_packet(P.SIMSTAT_PACKET, body)




CONFIG_DEFAULTS: dict[str, int] = {
    "rot_vel_max": 100, "trans_vel_max": 1000, "rot_accel": 100, "rot_decel": 100, "trans_accel": 300,
    "trans_decel": 600, "sip_cycle_ms": 100, "watchdog_ms": 2000,
}


def config_packet(name: str, robot_class: str, subclass: str, values: dict[str, int] | None = None) -> bytes:
    """A complete CONFIG packet (docs/PIONEER.md 4.6, MobileSim 0.9.8's field values: PID gains, bumpers and
    sonar cycle 0, autobaud 2, tops 9999); ``values`` override CONFIG_DEFAULTS (deg, mm, ms)."""
    v = {**CONFIG_DEFAULTS, **(values or {})}

    def h(*xs: int) -> bytes:  # int16 fields
        return struct.pack(f"<{len(xs)}h", *xs)

    def b(*xs: int) -> bytes:  # byte fields
        return bytes(xs)

    parts = [
        _cstr(robot_class), _cstr(subclass), _cstr("SIM"), b(0), h(9999, 9999, 9999, 9999, 400),
        _cstr(name), b(v["sip_cycle_ms"], 0, 0), h(0, 1), b(1), h(0, 0, v["watchdog_ms"]), b(0),
        h(0, 0, 0, 0),  # stall PWM, stall idle, joyvel, joyrvel
        h(v["rot_vel_max"], v["trans_vel_max"], v["rot_accel"], v["rot_decel"], 0, 0, 0,  # rot PID: 0
          v["trans_accel"], v["trans_decel"], 0, 0, 0),  # trans PID: 0 (MobileSim)
        b(0, 0, 0, 0, 2, 0),  # bumpers front/rear, charger, sonar cycle, autobaud 2, gyro (MobileSim)
        h(0), b(0, 0), h(0, 0), _cstr("S.0"), h(0, 0), b(0),
        h(9999, 9999, 0, 0, 0), h(0),  # lateral tops, current lateral vel/accel/decel, charge threshold
    ]
    return encode_packet(P.CONFIG_PACKET, b"".join(parts))
