"""Desired trajectories with analytic derivatives, evaluated on arrays of time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrajectorySample:
    """Position, velocity and acceleration, each (T, 3) in F0 (z up)."""

    t_s: np.ndarray
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray


@dataclass(frozen=True)
class Sinusoid:
    """r(t) = offset + amplitude * sin(omega t + phase), per axis."""

    amplitude_m: np.ndarray
    omega_rad_s: np.ndarray
    phase_rad: np.ndarray
    offset_m: np.ndarray

    @classmethod
    def from_config(cls, cfg) -> Sinusoid:
        return cls(
            *(
                np.asarray(v, dtype=float)
                for v in (cfg.amplitude_m, cfg.omega_rad_s, cfg.phase_rad, cfg.offset_m)
            )
        )

    def sample(self, t_s) -> TrajectorySample:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))[:, None]
        arg = self.omega_rad_s * t + self.phase_rad
        a, w = self.amplitude_m, self.omega_rad_s
        sin = np.sin(arg)  # once for the position and the acceleration
        return TrajectorySample(
            t[:, 0],
            self.offset_m + a * sin,
            a * w * np.cos(arg),
            -a * w**2 * sin,
        )
