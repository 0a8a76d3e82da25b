"""Gain presets: what each one is and where its numbers come from.

Pure data. A preset holds the three PID loops of eq. 14, their output limits, whether the xy
errors are height-scaled, and the descent law of eq. 15 and Algorithm 2.

- ``original``: the final gains of the original implementation (github.com/MikeS96/
  autonomous_landing_uav), converted to this controller's units and nothing else: image px
  error -> m/s (unscaled: that implementation had no height scaling), per image axis
  (x: 1.5/640, y: 1.5/480 m/s per px); its yaw loop took theta in degrees, so its gains are
  multiplied by 180/pi here (theta is in rad); its D term was ``kp * kd * de/dt`` (a backward
  difference), so kd here is kp*kd*180/pi with tau_d_s = T/2 = 0.025 s, which makes the Tustin
  differentiator of :mod:`.pid` exactly a backward difference at 20 Hz. Descent: 0.025 m per
  frame while ``|O_w - O_h| < 0.5 px``; land at 0.35 m.
- ``p``, ``pd``, ``pid``: this project's gains, *not* the paper's (the paper gives no numbers).
  They were chosen on the kinematic closed loop in ``tests/test_controller_landing.py``
  (first-order velocity lag 0.35 s, one frame of delay at 20 Hz, 0.5-1 px noise, straight-down
  camera), 150 px initial offset, height-scaled errors. With fx = 205.5 px (640 px over 2.0 rad)
  and the 4 m reference height, 1 m offset = 51.4 px, so the metric loop gain is
  ``K = kp * 51.4 [1/s]``:

  - p:   K = 0.69/s, critically damped with the 0.35 s lag (K = 1/(4*lag) = 0.71): settles to
    5 px in ~4.3 s from 4 m, overshoot < 2 px;
  - pd:  K = 1.0/s with kd/kp = 0.13 s of damping: ~3.9 s from 4 m, overshoot < 2 px;
  - pid: the PD at K = 0.9/s plus an integral, xy integrals running only once centred
    (DESCEND, FINAL: integral separation, so the approach does not wind them up). ki was
    re-tuned on the realistic sim (``padland eval landing --controller pid``): the ``default``
    scenario's 1 m/s wind holds the vehicle ~3 cm off the pad against the autopilot's velocity
    loop, and a pad moving at 0.3 m/s lags by v/K = 0.3 m, which only an integral removes.
    In-process, seeds 1-4: ki 0.0003 (T_i = 58 s, the kinematic plant's value) left the PD's
    offsets; ki 0.002: touchdown 3.0/2.8/1.3/3.1 cm; ki 0.005 (T_i = 3.5 s): 1.8/1.3/0.8/2.0 cm,
    and the ``moving`` scenario, which the PD never lands (0 of 10), landed (seeds 1, 2: 14
    and 13 cm off the centre, on the pad). On the kinematic plant it settles in 9.5 s.

  Yaw: theta is measured in rad, K_yaw = kp; limited by the yaw-rate limit. ``p`` and ``pd``
  have not been re-tuned on the realistic sim (pd lands the ``default`` scenario: 10 of 10,
  1.9 cm mean); the method is in ``docs/controller.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.controller.pid import PidGains

DEG_PER_RAD = 180.0 / math.pi


@dataclass(frozen=True)
class DescentLaw:
    """Eq. 15 and Algorithm 2's landing height.

    Attributes:
        step_m: Z_f, the descent step of eq. 15 [m].
        per_frame: True: Z_f is per frame (vz = Z_f / dt, the original implementation);
            False: vz = gain_per_s * Z_f.
        gain_per_s: k_z [1/s], used when not per_frame.
        square_tol_px: eq. 15's ``|O_w - O_h|`` tolerance [px].
        land_height_m: Algorithm 2's hand-over height [m] (the paper's 0.2 m).
    """

    step_m: float = 0.3
    per_frame: bool = False
    gain_per_s: float = 1.0
    square_tol_px: float = 5.0
    land_height_m: float = 0.2


@dataclass(frozen=True)
class GainPreset:
    """Gains of the image-x, image-y and yaw loops, their limits and the descent law.

    ``x``/``y`` map a centring error along image x/y [px] (times h/h_ref when
    ``height_scaled_gains``) to a velocity along that image axis [m/s]; ``yaw`` maps the heading
    error [rad] to a yaw rate [rad/s].
    """

    name: str
    description: str
    x: PidGains
    y: PidGains
    yaw: PidGains
    max_xy_speed_mps: float = 1.0
    max_yaw_rate_radps: float = 0.5
    height_scaled_gains: bool = True
    descent: DescentLaw = field(default_factory=DescentLaw)


def _xy(gains: PidGains) -> tuple[PidGains, PidGains]:
    return gains, gains


ORIGINAL_FRAME_S = 0.05  # [s] the 20 Hz camera the backward difference is matched to

PRESETS: dict[str, GainPreset] = {
    "original": GainPreset(
        "original", "the original implementation's final gains (unscaled px -> m/s)",
        x=PidGains(kp=0.00234375, ki=0.00046875, kd=0.0, tau_d_s=0.0),
        y=PidGains(kp=0.003125, ki=0.00046875, kd=0.0, tau_d_s=0.0),
        yaw=PidGains(kp=0.004 * DEG_PER_RAD, kd=0.004 * 0.0008 * DEG_PER_RAD,
                     tau_d_s=ORIGINAL_FRAME_S / 2),
        max_xy_speed_mps=0.75, max_yaw_rate_radps=0.35, height_scaled_gains=False,
        descent=DescentLaw(step_m=0.025, per_frame=True, square_tol_px=0.5,
                           land_height_m=0.35)),
    "p": GainPreset("p", "P, tuned on this project's kinematic test plant",
                    *_xy(PidGains(kp=0.0135)), yaw=PidGains(kp=0.7)),
    "pd": GainPreset("pd", "PD, tuned on this project's kinematic test plant",
                     *_xy(PidGains(kp=0.0195, kd=0.0025, tau_d_s=0.1)),
                     yaw=PidGains(kp=1.0, kd=0.05, tau_d_s=0.1)),
    "pid": GainPreset("pid", "PID, this project's, its integral re-tuned on the realistic sim",
                      *_xy(PidGains(kp=0.0175, ki=0.005, kd=0.0025, tau_d_s=0.1)),
                      yaw=PidGains(kp=0.9, ki=0.02, kd=0.05, tau_d_s=0.1)),
}
