"""PX4's MAVLink dialect as padland uses it: constants, mode decoding, message fields, commands.

Pure: no sockets, no pymavlink, no clock (time is passed in). The shell turns these values into
pymavlink calls. Facts from PX4's source/docs (see /work/shared/PX4-MAVLINK.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

from schemas import FlightMode, LandedState, Setpoint, SetpointMode

# -- identities ------------------------------------------------------------------------------
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_INVALID = 8
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_TYPE_GCS = 6
MAV_STATE_CRITICAL = 5
LOCKSTEP_NAME = b"PADLAND_LS"  # NAMED_VALUE_INT asking padland's sim for lockstep
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# -- SET_POSITION_TARGET_LOCAL_NED -------------------------------------------------------------
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
# type_mask ignore bits: x 1, y 2, z 4, vx 8, vy 16, vz 32, ax 64, ay 128, az 256, force 512,
# yaw 1024, yaw_rate 2048. Velocity + yaw rate: ignore position, acceleration and yaw (force
# 512 clear: accelerations, if used, are accelerations).
TYPE_MASK_VELOCITY_YAW_RATE = 1 | 2 | 4 | 64 | 128 | 256 | 1024
assert TYPE_MASK_VELOCITY_YAW_RATE == 0x05C7
TIME_BOOT_MS_MODULO = 2**32  # uint32 field

# -- commands ----------------------------------------------------------------------------------
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_PRECLAND = 23  # PX4's precision land (AUTO.PRECLAND)
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400

COMMAND_NAMES = {MAV_CMD_NAV_LAND: "NAV_LAND", MAV_CMD_NAV_TAKEOFF: "NAV_TAKEOFF",
                 MAV_CMD_NAV_PRECLAND: "NAV_PRECLAND",
                 MAV_CMD_NAV_RETURN_TO_LAUNCH: "NAV_RETURN_TO_LAUNCH",
                 MAV_CMD_DO_SET_MODE: "DO_SET_MODE",
                 MAV_CMD_COMPONENT_ARM_DISARM: "COMPONENT_ARM_DISARM"}

NAN = math.nan
Params = tuple[float, float, float, float, float, float, float]


class Px4MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE (bits 16-23 of custom_mode)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO (bits 24-31 of custom_mode)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    PRECLAND = 9


class CommandResult(IntEnum):
    """MAV_RESULT, plus TIMED_OUT (-1) when no ACK came after every try."""

    TIMED_OUT = -1
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6

    @property
    def ok(self) -> bool:
        """Whether the autopilot took the command (ACCEPTED or IN_PROGRESS)."""
        return self in (CommandResult.ACCEPTED, CommandResult.IN_PROGRESS)


_MAIN_MODES = {Px4MainMode.MANUAL: FlightMode.MANUAL, Px4MainMode.ALTCTL: FlightMode.ALTCTL,
               Px4MainMode.POSCTL: FlightMode.POSCTL, Px4MainMode.ACRO: FlightMode.ACRO,
               Px4MainMode.OFFBOARD: FlightMode.OFFBOARD,
               Px4MainMode.STABILIZED: FlightMode.STABILIZED}
_AUTO_MODES = {Px4AutoSubMode.TAKEOFF: FlightMode.AUTO_TAKEOFF,
               Px4AutoSubMode.LOITER: FlightMode.AUTO_LOITER,
               Px4AutoSubMode.MISSION: FlightMode.AUTO_MISSION,
               Px4AutoSubMode.RTL: FlightMode.AUTO_RTL, Px4AutoSubMode.LAND: FlightMode.AUTO_LAND,
               Px4AutoSubMode.PRECLAND: FlightMode.AUTO_PRECLAND}
_LANDED = {1: LandedState.ON_GROUND, 2: LandedState.IN_AIR, 3: LandedState.TAKEOFF,
           4: LandedState.LANDING}


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode: ``main << 16 | sub << 24``."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def decode_custom_mode(custom_mode: int) -> FlightMode:
    """The flight mode in a PX4 HEARTBEAT.custom_mode (UNKNOWN for anything else)."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    if main == Px4MainMode.AUTO:
        return _AUTO_MODES.get(sub, FlightMode.UNKNOWN)  # type: ignore[call-overload]
    return _MAIN_MODES.get(main, FlightMode.UNKNOWN)  # type: ignore[call-overload]


def decode_landed_state(value: int) -> LandedState:
    """EXTENDED_SYS_STATE.landed_state as a :class:`LandedState` (UNDEFINED if unknown)."""
    return _LANDED.get(value, LandedState.UNDEFINED)


def is_armed(base_mode: int) -> bool:
    """HEARTBEAT.base_mode has SAFETY_ARMED."""
    return bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


# -- setpoints -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PositionTarget:
    """The fields of SET_POSITION_TARGET_LOCAL_NED (target system/component added by the shell).

    Velocities in ``coordinate_frame`` [m/s], yaw rate [rad/s]; positions, accelerations and
    yaw are ignored by ``type_mask`` and sent as 0.
    """

    time_boot_ms: int
    vx: float
    vy: float
    vz: float
    yaw_rate: float
    coordinate_frame: int = MAV_FRAME_BODY_NED
    type_mask: int = TYPE_MASK_VELOCITY_YAW_RATE
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    afx: float = 0.0
    afy: float = 0.0
    afz: float = 0.0
    yaw: float = 0.0


def time_boot_ms(stamp_ns: int) -> int:
    """The setpoint's ``time_boot_ms``: ``(stamp_ns // 1_000_000) % 2**32``."""
    return (stamp_ns // 1_000_000) % TIME_BOOT_MS_MODULO


def setpoint_target(setpoint: Setpoint) -> PositionTarget:
    """SET_POSITION_TARGET_LOCAL_NED for a controller setpoint (BODY_NED, mask 0x05C7).

    HOLD, LAND and RTL setpoints are sent as zero velocity whatever their fields say (for LAND
    and RTL the autopilot's own mode takes over).
    """
    stamp = time_boot_ms(setpoint.header.stamp_ns)
    if setpoint.mode in (SetpointMode.HOLD, SetpointMode.LAND, SetpointMode.RTL):
        return hold_target(stamp)
    return PositionTarget(stamp, setpoint.vx_body_mps, setpoint.vy_body_mps,
                          setpoint.vz_body_mps, setpoint.yaw_rate_radps)


def hold_target(time_boot_ms_value: int) -> PositionTarget:
    """Zero velocity, zero yaw rate (keeps ``time_boot_ms`` of the setpoint it replaces)."""
    return PositionTarget(time_boot_ms_value % TIME_BOOT_MS_MODULO, 0.0, 0.0, 0.0, 0.0)


# -- command parameters ---------------------------------------------------------------------------
def arm_params(arm: bool = True) -> Params:
    """MAV_CMD_COMPONENT_ARM_DISARM: p1 1 arm / 0 disarm, no force."""
    return (1.0 if arm else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def takeoff_params(altitude_amsl_m: float) -> Params:
    """MAV_CMD_NAV_TAKEOFF to ``altitude_amsl_m`` (PX4 reads p7 as AMSL); lat/lon/yaw NaN."""
    return (NAN, 0.0, 0.0, NAN, NAN, NAN, float(altitude_amsl_m))


def offboard_params() -> Params:
    """MAV_CMD_DO_SET_MODE to OFFBOARD: p1 custom mode enabled, p2 main mode 6."""
    return (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(Px4MainMode.OFFBOARD), 0.0,
            0.0, 0.0, 0.0, 0.0)


def rtl_params() -> Params:
    """MAV_CMD_NAV_RETURN_TO_LAUNCH (no parameters)."""
    return (0.0,) * 7  # type: ignore[return-value]


def land_params() -> Params:
    """MAV_CMD_NAV_LAND here (all params NaN: the autopilot's defaults)."""
    return (NAN,) * 7  # type: ignore[return-value]


# -- command retries ------------------------------------------------------------------------------
@dataclass(frozen=True)
class CommandToSend:
    """One COMMAND_LONG to write now."""

    command: int
    params: Params
    confirmation: int


@dataclass(frozen=True)
class CommandOutcome:
    """The final result of a command after ``tries`` sends."""

    command: int
    result: CommandResult
    tries: int
    reason: str = ""  # the autopilot's STATUSTEXT explaining a refusal, if any
    queued_s: float = 0.0  # [s] wall: when the command was queued

    @property
    def name(self) -> str:
        """The command's MAV_CMD name."""
        return COMMAND_NAMES.get(self.command, str(self.command))


@dataclass
class _Pending:
    command: int
    params: Params
    tries: int = 0
    last_sent_s: float | None = None
    in_progress: bool = False
    retry_until_s: float | None = None
    provisional_s: float | None = None  # a first ACCEPTED of a two-ACK command, at this time
    queued_s: float = 0.0


@dataclass
class CommandSender:
    """COMMAND_LONG with retries: resend with confirmation + 1 until an ACK, then a result.

    ``send`` queues a command (replacing a pending one with the same number); ``due`` returns
    what to write now: the first send at once, then a retry every ``ack_timeout_s`` without an
    ACK, up to ``max_tries`` sends, after which the result is TIMED_OUT. ACCEPTED, DENIED,
    UNSUPPORTED, FAILED and CANCELLED are final; TEMPORARILY_REJECTED is retried like a missing
    ACK (its last occurrence is the result); IN_PROGRESS stops the retries and counts as taken
    (:attr:`CommandResult.ok`) when no final ACK follows within ``ack_timeout_s * max_tries``.
    Finished commands are collected by :meth:`take_finished`.

    PX4 answers DO_SET_MODE twice (``mavlink_receiver.cpp`` ACKs ACCEPTED on receipt, then
    commander sends its verdict; seen on PX4 SIH): for commands in ``two_ack_commands`` an
    ACCEPTED is provisional and the verdict is the next ACK, or ACCEPTED if none follows within
    ``ack_timeout_s``. A command queued with ``retry_window_s`` (arming, while PX4 starts up) is
    retried on TEMPORARILY_REJECTED until that long after its first send, not ``max_tries``.
    """

    ack_timeout_s: float = 1.0
    max_tries: int = 5
    sent: int = 0
    retried: int = 0
    _pending: dict[int, _Pending] = field(default_factory=dict)
    _finished: list[CommandOutcome] = field(default_factory=list)
    _last_result: dict[int, CommandResult] = field(default_factory=dict)
    two_ack_commands: frozenset[int] = frozenset({MAV_CMD_DO_SET_MODE})

    def __post_init__(self) -> None:
        if not self.ack_timeout_s > 0.0 or self.max_tries < 1:
            raise ValueError(f"need ack_timeout_s > 0 and max_tries >= 1, got "
                             f"{self.ack_timeout_s!r}, {self.max_tries!r}")

    def send(self, command: int, params: Params, now_s: float,
             retry_window_s: float | None = None) -> None:
        """Queue ``command``; the first send is returned by the next :meth:`due`.

        Args:
            command: MAV_CMD number.
            params: its seven params.
            now_s: wall time [s].
            retry_window_s: retry TEMPORARILY_REJECTED until this long after ``now_s``
                (instead of ``max_tries`` sends).
        """
        deadline = None if retry_window_s is None else now_s + retry_window_s
        self._pending[command] = _Pending(command, params, retry_until_s=deadline,
                                          queued_s=now_s)
        self._last_result.pop(command, None)

    def pending(self, command: int) -> bool:
        """Whether ``command`` still waits for its result."""
        return command in self._pending

    def due(self, now_s: float) -> list[CommandToSend]:
        """The sends (and retries) to write now; moves exhausted commands to finished."""
        out: list[CommandToSend] = []
        for cmd, p in list(self._pending.items()):
            if p.provisional_s is not None:
                if now_s - p.provisional_s >= self.ack_timeout_s:
                    self._finish(p, CommandResult.ACCEPTED)  # no verdict followed: taken
                continue
            if p.last_sent_s is not None and now_s - p.last_sent_s < self.ack_timeout_s:
                continue
            if p.in_progress:
                if now_s - (p.last_sent_s or now_s) >= self.ack_timeout_s * self.max_tries:
                    self._finish(p, CommandResult.IN_PROGRESS)
                continue
            windowed = (p.retry_until_s is not None and now_s < p.retry_until_s
                        and self._last_result.get(cmd) is CommandResult.TEMPORARILY_REJECTED)
            if p.tries >= self.max_tries and not windowed:
                self._finish(p, self._last_result.get(cmd, CommandResult.TIMED_OUT))
                continue
            if p.retry_until_s is not None and now_s >= p.retry_until_s and p.tries:
                self._finish(p, self._last_result.get(cmd, CommandResult.TIMED_OUT))
                continue
            out.append(CommandToSend(cmd, p.params, confirmation=min(p.tries, 255)))
            if p.tries:
                self.retried += 1
            self.sent += 1
            p.tries += 1
            p.last_sent_s = now_s
        return out

    def on_ack(self, command: int, result: int, now_s: float) -> CommandOutcome | None:
        """Handle a COMMAND_ACK; returns the outcome if it finished the command.

        The outcome is also queued for :meth:`take_finished`. An ACK for a command that is not
        pending (late duplicate) is ignored; an unknown result code counts as FAILED.
        """
        p = self._pending.get(command)
        if p is None:
            return None
        try:
            res = CommandResult(result)
        except ValueError:
            res = CommandResult.FAILED
        if res is CommandResult.IN_PROGRESS:
            p.in_progress = True
            p.last_sent_s = now_s
            return None
        if res is CommandResult.TEMPORARILY_REJECTED:
            self._last_result[command] = res
            p.provisional_s = None
            return None  # retried by due() after ack_timeout_s
        if (res is CommandResult.ACCEPTED and command in self.two_ack_commands
                and p.provisional_s is None):
            p.provisional_s = now_s  # the receiver's ACK; commander's verdict follows
            return None
        return self._finish(p, res)

    def _finish(self, p: _Pending, result: CommandResult) -> CommandOutcome:
        del self._pending[p.command]
        outcome = CommandOutcome(p.command, result, p.tries, queued_s=p.queued_s)
        self._finished.append(outcome)
        return outcome

    def take_finished(self) -> list[CommandOutcome]:
        """Outcomes finished since the last call (by ACK or by running out of tries)."""
        out, self._finished = self._finished, []
        return out
