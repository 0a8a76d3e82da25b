"""PX4's parameter protocol for the stand-in: the parameters it models, as PX4 sends them.

Pure: no sockets; incoming pymavlink messages in, PARAM_VALUE replies out (built with the
stand-in's ``MAVLink`` factory).

PX4 behaviour followed (``src/modules/mavlink/mavlink_parameters.cpp``; each point checked against
the PX4 SIH build on this machine, ``/work/shared/PX4-SITL.md``):

* PARAM_REQUEST_LIST: every parameter once as PARAM_VALUE with ``param_index`` and
  ``param_count``; indices follow the names in sorted order (PX4's parameter table is sorted).
* PARAM_REQUEST_READ by name (``param_index`` -1) or by index: one PARAM_VALUE; an unknown name
  or index gets no answer at all.
* PARAM_SET of a known name: the value is stored and echoed as PARAM_VALUE (PX4 echoes the new
  value); an unknown name gets no answer.
* INT32 parameters (MAV_PARAM_TYPE_INT32 = 6) travel as the raw bytes of the integer in the
  float field ("bytewise" encoding), REAL32 (9) as the float.

Defaults are the values PX4 SIH (airframe 10040, v1.17 development line) reported here; where the
stand-in's own :class:`~services.sim.px4.Px4Params` field models a parameter, its value is the
one reported (so what a client reads is what the vehicle does), and a set changes that field.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

PARAM_TYPE_INT32 = 6  # MAV_PARAM_TYPE_INT32
PARAM_TYPE_REAL32 = 9  # MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True)
class ParamDef:
    """One modelled PX4 parameter.

    Attributes:
        name: PX4's name (at most 16 characters).
        param_type: PARAM_TYPE_INT32 or PARAM_TYPE_REAL32.
        default: PX4's default, used when no :class:`Px4Params` field models it.
        field: the :class:`~services.sim.px4.Px4Params` field it sets, or None (stored only).
    """

    name: str
    param_type: int
    default: float
    field: str | None = None


_I, _F = PARAM_TYPE_INT32, PARAM_TYPE_REAL32
# Values as PX4 SIH reported them on this machine (PARAM_REQUEST_READ, 2026-12-13).
PARAMS: tuple[ParamDef, ...] = (
    ParamDef("COM_ARMABLE", _I, 1),
    ParamDef("COM_ARM_CHK_ESCS", _I, 0),
    ParamDef("COM_ARM_IMU_ACC", _F, 0.7),
    ParamDef("COM_ARM_MAG_STR", _I, 2),
    ParamDef("COM_ARM_WO_GPS", _I, 1),
    ParamDef("COM_DISARM_LAND", _F, 2.0, "com_disarm_land_s"),
    ParamDef("COM_DISARM_PRFLT", _F, 10.0, "com_disarm_prflt_s"),
    ParamDef("COM_FAIL_ACT_T", _F, 5.0),
    ParamDef("COM_OBL_RC_ACT", _I, 0, "com_obl_rc_act"),
    ParamDef("COM_OF_LOSS_T", _F, 1.0, "com_of_loss_t_s"),
    ParamDef("COM_RCL_EXCEPT", _I, 0),
    ParamDef("COM_RC_IN_MODE", _I, 1),
    ParamDef("LNDMC_XY_VEL_MAX", _F, 1.5),
    ParamDef("LNDMC_Z_VEL_MAX", _F, 0.25),
    ParamDef("MAV_SYS_ID", _I, 1),
    ParamDef("MIS_TAKEOFF_ALT", _F, 2.5, "takeoff_alt_m"),
    ParamDef("MPC_LAND_ALT1", _F, 10.0),
    ParamDef("MPC_LAND_ALT2", _F, 5.0),
    ParamDef("MPC_LAND_CRWL", _F, 0.3),
    ParamDef("MPC_LAND_SPEED", _F, 0.7, "land_speed_mps"),
    ParamDef("MPC_TKO_SPEED", _F, 1.5, "takeoff_speed_mps"),
    ParamDef("MPC_XY_P", _F, 0.95, "position_gain_1ps"),
    ParamDef("MPC_XY_VEL_MAX", _F, 12.0),
    ParamDef("MPC_Z_P", _F, 1.0),
    ParamDef("MPC_Z_VEL_MAX_DN", _F, 1.5, "rtl_descent_speed_mps"),
    ParamDef("MPC_Z_VEL_MAX_UP", _F, 3.0, "rtl_climb_speed_mps"),
    ParamDef("NAV_ACC_RAD", _F, 2.0),
    ParamDef("NAV_DLL_ACT", _I, 0),
    ParamDef("NAV_RCL_ACT", _I, 2, "nav_rcl_act"),
    ParamDef("PLD_BTOUT", _F, 5.0, "pld_btout_s"),
    ParamDef("PLD_FAPPR_ALT", _F, 0.1, "pld_fappr_alt_m"),
    ParamDef("PLD_HACC_RAD", _F, 0.2, "pld_hacc_rad_m"),
    ParamDef("PLD_MAX_SRCH", _I, 3, "pld_max_srch"),
    ParamDef("PLD_SRCH_ALT", _F, 10.0, "pld_srch_alt_m"),
    ParamDef("PLD_SRCH_TOUT", _F, 10.0, "pld_srch_tout_s"),
    ParamDef("RTL_DESCEND_ALT", _F, 10.0, "rtl_descend_alt_m"),
    ParamDef("RTL_LAND_DELAY", _F, 0.0),
    ParamDef("RTL_RETURN_ALT", _F, 30.0, "rtl_return_alt_m"),
    ParamDef("SYS_AUTOSTART", _I, 10040),
)
assert [p.name for p in PARAMS] == sorted(p.name for p in PARAMS)


def encode_value(value: float, param_type: int) -> float:
    """The float PARAM_VALUE/PARAM_SET carries: INT32 as its raw bytes, REAL32 as is."""
    if param_type == PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(wire: float, param_type: int) -> float:
    """The value in a PARAM_VALUE/PARAM_SET float field (inverse of :func:`encode_value`)."""
    if param_type == PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


def _param_id(raw: Any) -> str:
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]


class ParamStore:
    """The stand-in's parameters; :meth:`handle` answers the parameter protocol.

    Args:
        mav: the ``MAVLink`` instance used as a message factory.
        initial: current values by name (e.g. from the stand-in's Px4Params); missing ones
            take PX4's default.
        on_set: called with (definition, new value) after a PARAM_SET took effect.
    """

    def __init__(self, mav: Any, initial: dict[str, float] | None = None,
                 on_set: Callable[[ParamDef, float], None] | None = None) -> None:
        self.mav = mav
        self._defs = {p.name: p for p in PARAMS}
        self._index = {p.name: i for i, p in enumerate(PARAMS)}
        self.values = {p.name: float((initial or {}).get(p.name, p.default)) for p in PARAMS}
        self._on_set = on_set

    def get(self, name: str) -> float:
        """The current value of ``name``."""
        return self.values[name]

    def _value_msg(self, name: str) -> Any:
        d = self._defs[name]
        return self.mav.param_value_encode(name.encode("ascii"),
                                           encode_value(self.values[name], d.param_type),
                                           d.param_type, len(PARAMS), self._index[name])

    def handle(self, msg: Any) -> list[Any] | None:
        """Answer PARAM_REQUEST_LIST / READ / SET; None if ``msg`` is not one of them."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self._value_msg(p.name) for p in PARAMS]
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index >= len(PARAMS):
                    return []
                return [self._value_msg(PARAMS[msg.param_index].name)]
            name = _param_id(msg.param_id)
            return [self._value_msg(name)] if name in self._defs else []
        if kind == "PARAM_SET":
            name = _param_id(msg.param_id)
            d = self._defs.get(name)
            if d is None:
                return []
            # PX4 stores what the client sent as the parameter's own type.
            value = decode_value(float(msg.param_value), d.param_type)
            if not math.isfinite(value):
                return [self._value_msg(name)]
            self.values[name] = value
            if self._on_set is not None:
                self._on_set(d, value)
            return [self._value_msg(name)]
        return None
