"""A discrete PID with trapezoidal (Tustin) integration and derivation, as the paper's eq. 14.

Pure: numbers in, numbers out; no bus, no settings, no clock. The sample time ``dt_s`` is passed
on every call (the controller takes it from consecutive track-state stamps), so it may vary.

Discrete equations, with T = dt_s of this sample, e_k the error now and e_{k-1} the previous one::

    p_k = kp * e_k                                                   (proportional)
    i_k = i_{k-1} + ki * T/2 * (e_k + e_{k-1})                       (trapezoidal integral)
    d_k = a * d_{k-1} + b * (e_k - e_{k-1})                          (Tustin of kd*s/(tau*s+1))
          a = (2*tau - T) / (2*tau + T),   b = 2*kd / (2*tau + T)
    u_k = clamp(p_k + i_k + d_k, u_min, u_max)

With ``tau_d_s = 0`` the derivative is the pure trapezoidal (bilinear) differentiator
``d_k = -d_{k-1} + 2*kd/T * (e_k - e_{k-1})``: its pole sits at z = -1, so any noise produces a
sign-alternating term that never decays. It is there because the paper names it; use a filter
time constant of at least one sample (the presets use 0.1 s at 20 Hz) in flight.

First sample after construction or :meth:`Pid.reset`: there is no previous error, so
e_{k-1} := e_k (no integral step, no derivative kick) and ``dt_s`` is not used.

Anti-windup by conditional integration (clamping): the new integral is kept only if the
unclamped output is inside the limits, or if this step's integral change drives the output back
towards them; otherwise the integral is frozen at its previous value. The integral itself is also
bounded to [u_min, u_max], so after a long saturation it recovers within a few samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PidGains:
    """Gains of one loop: ``u = kp*e + ki*integral(e) + kd*de/dt`` (derivative low-passed).

    Attributes:
        kp: proportional gain [output unit / error unit].
        ki: integral gain [output unit / (error unit * s)].
        kd: derivative gain [output unit * s / error unit].
        tau_d_s: derivative filter time constant [s]; 0 = pure trapezoidal differentiator.
    """

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    tau_d_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "tau_d_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")


class Pid:
    """One PID loop; see the module docstring for the discrete equations.

    Args:
        gains: the loop's gains.
        u_min: lower output limit.
        u_max: upper output limit (> u_min).

    Raises:
        ValueError: if the limits are not finite or not ordered.
    """

    def __init__(self, gains: PidGains, u_min: float, u_max: float) -> None:
        if not (math.isfinite(u_min) and math.isfinite(u_max) and u_min < u_max):
            raise ValueError(f"need finite u_min < u_max, got {u_min!r}, {u_max!r}")
        self.gains = gains
        self.u_min = u_min
        self.u_max = u_max
        self.reset()

    def reset(self) -> None:
        """Forget the integral, the derivative state and the previous error."""
        self.integral = 0.0
        self.derivative = 0.0
        self.output = 0.0
        self.saturated = False
        self._e_prev: float | None = None

    @property
    def primed(self) -> bool:
        """Whether a previous sample exists (so the next update uses ``dt_s``)."""
        return self._e_prev is not None

    def update(self, error: float, dt_s: float, integrate: bool = True) -> float:
        """Advance one sample and return the clamped output u_k.

        Args:
            error: e_k, setpoint minus measurement.
            dt_s: time since the previous sample [s]; ignored on the first sample.
            integrate: False holds the integral where it is (integral separation: the caller
                integrates only near the setpoint, so a large approach does not wind it up).

        Raises:
            ValueError: if ``error`` is not finite, or ``dt_s`` is not finite and > 0 on a
                sample that has a predecessor.
        """
        if not math.isfinite(error):
            raise ValueError(f"error must be finite, got {error!r}")
        g = self.gains
        if self._e_prev is None:
            integral, derivative = self.integral, 0.0
        else:
            if not (math.isfinite(dt_s) and dt_s > 0.0):
                raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
            # i_k = i_{k-1} + ki*T/2*(e_k + e_{k-1})
            integral = self.integral + (g.ki * dt_s / 2.0 * (error + self._e_prev)
                                        if integrate else 0.0)
            # d_k = a*d_{k-1} + b*(e_k - e_{k-1})
            a = (2.0 * g.tau_d_s - dt_s) / (2.0 * g.tau_d_s + dt_s)
            b = 2.0 * g.kd / (2.0 * g.tau_d_s + dt_s)
            derivative = a * self.derivative + b * (error - self._e_prev)
        proportional = g.kp * error
        unclamped = proportional + integral + derivative
        step = integral - self.integral
        pushes_out = (unclamped > self.u_max and step > 0.0) or (unclamped < self.u_min
                                                                  and step < 0.0)
        if pushes_out:  # conditional integration: freeze the integral while saturated
            integral = self.integral
            unclamped = proportional + integral + derivative
        self.integral = min(max(integral, self.u_min), self.u_max)
        self.derivative = derivative
        self._e_prev = error
        self.output = min(max(unclamped, self.u_min), self.u_max)
        self.saturated = self.output != unclamped
        return self.output
