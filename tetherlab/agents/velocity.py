"""The PID baseline's own velocity, when the positioning measures none (motion capture): a
constant-velocity Kalman filter on the measured position, per axis, state [p, v], driven by
piecewise-constant white acceleration of σ_a (Bar-Shalom's discrete white-noise acceleration
model). The baseline so needs nothing of the ESO it is compared with. Pure: no I/O.

    x+ = F x, F = [[1, T], [0, 1]],  Q = σ_a² [[T⁴/4, T³/2], [T³/2, T²]],  z = p + n, n ~ N(0, σ_p²)
"""

from __future__ import annotations

import numpy as np


class VelocityKalman:
    def __init__(self, accel_sigma_m_s2: float, position_sigma_m: float):
        self.q = float(accel_sigma_m_s2) ** 2
        self.r = max(float(position_sigma_m), 1e-6) ** 2  # a perfect sensor still needs R > 0
        self.x: np.ndarray | None = None  # (3, 2): p, v per axis
        self.P = np.zeros((3, 2, 2))
        self.t: float | None = None

    @property
    def velocity(self) -> np.ndarray:
        return np.zeros(3) if self.x is None else self.x[:, 1].copy()

    @property
    def position(self) -> np.ndarray | None:
        return None if self.x is None else self.x[:, 0].copy()

    def predict(self, t_s: float) -> None:
        """The model's prediction to t_s, no correction (alone: a tick with no sample)."""
        if self.x is None or t_s <= self.t:
            return
        T = t_s - self.t
        F = np.array([[1.0, T], [0.0, 1.0]])
        Q = self.q * np.array([[T**4 / 4, T**3 / 2], [T**3 / 2, T**2]])
        self.x = self.x @ F.T
        self.P = F @ self.P @ F.T + Q
        self.t = t_s

    def update(self, t_s: float, measured_pos) -> np.ndarray:
        """The sample at t_s: predicted to it, then corrected. Returns the velocity."""
        z = np.asarray(measured_pos, float)
        if self.x is None:
            # the first sample: position known to σ_p, velocity unknown (a loose prior)
            self.x = np.stack([z, np.zeros(3)], axis=1)
            self.P = np.tile(np.diag([self.r, 1.0]), (3, 1, 1))
            self.t = t_s
            return self.velocity
        if t_s <= self.t:
            return self.velocity
        self.predict(t_s)
        x, P = self.x, self.P
        s = P[:, 0, 0] + self.r  # H = [1, 0]
        k = P[:, :, 0] / s[:, None]  # (3, 2)
        x = x + k * (z - x[:, 0])[:, None]
        ikh = np.eye(2) - k[:, :, None] * np.array([1.0, 0.0])[None, None, :]
        # Joseph form: symmetric and positive whatever the rounding
        P = ikh @ P @ ikh.transpose(0, 2, 1) + self.r * k[:, :, None] * k[:, None, :]
        self.x, self.P = x, P
        return self.velocity
