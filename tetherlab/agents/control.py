"""The agents' position controllers, pure: the paper's output-feedback law (eq. 37) and the
PID baseline of the indoor comparison. Both return the commanded acceleration u of eq. 34
(u = f R e3 / m + g), which the autopilot flies as an acceleration target."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def eso_output_feedback(r_meas, v_hat, xi_hat, r_d, v_d, a_d, k1: float, k2: float):
    """Eq. 37: u = r̈_d − k1 (v̂ − ṙ_d) − k2 (r − r_d) − ξ̂. Only the measured position and
    the observer's estimates: no velocity measurement, no payload state."""
    return (
        np.asarray(a_d)
        - k1 * (np.asarray(v_hat) - v_d)
        - k2 * (np.asarray(r_meas) - r_d)
        - np.asarray(xi_hat)
    )


def saturate(u, xy_max: float, z_max: float) -> np.ndarray:
    """The command the autopilot can fly: horizontal norm at most xy_max (its tilt limit),
    vertical within ±z_max. Direction is kept horizontally."""
    u = np.array(u, dtype=float)
    h = float(np.hypot(u[0], u[1]))
    if h > xy_max:
        u[:2] *= xy_max / h
    u[2] = min(max(u[2], -z_max), z_max)
    return u


@dataclass
class Pid:
    """u = r̈_d + kp (r_d − r) + kd (ṙ_d − ṙ) + ki ∫ (r_d − r), with ṙ measured (the PID needs
    position and velocity, as the paper says of its baseline). The integral is clamped."""

    kp: float = 2.0
    kd: float = 1.5
    ki: float = 0.5
    i_max: float = 6.0  # m/s² of integral action, at most
    integ: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __call__(self, r_meas, v_meas, r_d, v_d, a_d, dt: float) -> np.ndarray:
        err = np.asarray(r_d) - r_meas
        self.integ = np.clip(self.integ + self.ki * err * dt, -self.i_max, self.i_max)
        return np.asarray(a_d) + self.kp * err + self.kd * (np.asarray(v_d) - v_meas) + self.integ
