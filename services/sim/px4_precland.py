"""PX4's precision landing (AUTO.PRECLAND) for the stand-in: LANDING_TARGET in, a descent out.

Pure: times are sim time [s], positions local NED [m].

Modelled on PX4's navigator ``src/modules/navigator/precland.cpp`` with its PLD_* parameters, and
on its MAVLink receiver (``handle_message_landing_target``, checked on PX4 SIH: only
``position_valid = 1`` in MAV_FRAME_LOCAL_NED is used directly as the target pose; other frames
are refused with a STATUSTEXT; angles alone go to the IR-LOCK estimator, which SIH does not run):

* start: target seen within PLD_BTOUT -> horizontal approach; otherwise search.
* horizontal approach: fly over the target at the current height; within PLD_HACC_RAD ->
  descend above target.
* descend above target: descend at MPC_LAND_SPEED while holding over the target; below
  PLD_FAPPR_ALT above ground -> final approach (straight down, no corrections).
* target lost for more than PLD_BTOUT (before the final approach) -> search: climb to
  PLD_SRCH_ALT above home and wait up to PLD_SRCH_TOUT for it; after PLD_MAX_SRCH searches ->
  fallback: a normal land where the vehicle is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

START, HORIZONTAL, DESCEND, FINAL, SEARCH, FALLBACK = (
    "start", "horizontal_approach", "descend_above_target", "final_approach", "search",
    "fallback")


@dataclass(frozen=True)
class PrecLandParams:
    """PLD_* parameters and the descent speed."""

    btout_s: float = 5.0  # PLD_BTOUT
    hacc_rad_m: float = 0.2  # PLD_HACC_RAD
    fappr_alt_m: float = 0.1  # PLD_FAPPR_ALT
    srch_alt_m: float = 10.0  # PLD_SRCH_ALT
    srch_tout_s: float = 10.0  # PLD_SRCH_TOUT
    max_srch: int = 3  # PLD_MAX_SRCH
    land_speed_mps: float = 0.7  # MPC_LAND_SPEED


@dataclass(frozen=True)
class PrecLandCommand:
    """What the position controller should do now.

    Hold or fly to ``xy_ned_m`` (None: no horizontal target), and either descend at ``vz_mps``
    or hold ``z_ned_m``.
    """

    xy_ned_m: np.ndarray | None
    vz_mps: float | None
    z_ned_m: float | None


class PrecLand:
    """One precision landing; :meth:`command` each control step."""

    def __init__(self, params: PrecLandParams, ground_z_m: float) -> None:
        self.params = params
        self.ground_z_m = ground_z_m
        self.state = START
        self.target_ned_m: np.ndarray | None = None
        self.target_time_s: float | None = None
        self.searches = 0
        self._search_since_s = 0.0

    def on_target(self, position_ned_m: np.ndarray, now_s: float) -> None:
        """A LANDING_TARGET with a valid local-NED position."""
        self.target_ned_m = np.asarray(position_ned_m, dtype=float)
        self.target_time_s = now_s

    def target_fresh(self, now_s: float) -> bool:
        """Whether the target was seen within PLD_BTOUT."""
        t = self.target_time_s
        return t is not None and now_s - t <= self.params.btout_s

    def _search(self, now_s: float) -> None:
        if self.searches >= self.params.max_srch:
            self.state = FALLBACK
            return
        self.searches += 1
        self.state = SEARCH
        self._search_since_s = now_s

    def command(self, now_s: float, position_ned_m: np.ndarray) -> PrecLandCommand:
        """Advance the state machine and return the command for now."""
        p, height = self.params, self.ground_z_m - float(position_ned_m[2])
        fresh = self.target_fresh(now_s)
        if self.state == START:
            self.state = HORIZONTAL if fresh else SEARCH
            if not fresh:
                self._search(now_s)
        if self.state in (HORIZONTAL, DESCEND) and not fresh:
            self._search(now_s)
        if self.state == SEARCH:
            if fresh:
                self.state = HORIZONTAL
            elif now_s - self._search_since_s > p.srch_tout_s:
                self._search(now_s)
        if self.state == HORIZONTAL and self.target_ned_m is not None and float(
                np.linalg.norm(self.target_ned_m[:2] - position_ned_m[:2])) <= p.hacc_rad_m:
            self.state = DESCEND
        if self.state == DESCEND and height <= p.fappr_alt_m:
            self.state = FINAL
        if self.state == HORIZONTAL:
            return PrecLandCommand(self.target_ned_m[:2].copy(), None, float(position_ned_m[2]))
        if self.state == DESCEND:
            return PrecLandCommand(self.target_ned_m[:2].copy(), p.land_speed_mps, None)
        if self.state == SEARCH:
            return PrecLandCommand(None, None, self.ground_z_m - p.srch_alt_m)
        return PrecLandCommand(None, p.land_speed_mps, None)  # FINAL, FALLBACK: land here
