"""The disturbance force d_i of eqs. 2 and 34 on each UAV: what the model leaves out (rotor
wash of the neighbours and its recirculation indoors, blade flapping, battery sag, airframe
asymmetry). A first-order Gauss-Markov process per UAV and axis, stepped at its own rate and
held between updates, with stationary standard deviation exactly σ:

    d_{k+1} = φ d_k + σ sqrt(1 - φ²) w_k,   φ = exp(-Δt / τ),   w_k ~ N(0, I)

It starts from its stationary distribution. Zero σ: no disturbance (the default)."""

from __future__ import annotations

import numpy as np


class GaussMarkovForce:
    def __init__(self, n: int, sigma_n: float, tau_s: float, dt_s: float, rng):
        self.phi = float(np.exp(-dt_s / tau_s))
        self.gain = sigma_n * float(np.sqrt(1.0 - self.phi**2))
        self.rng = rng
        self.force_n = sigma_n * rng.standard_normal((n, 3))

    def step(self) -> np.ndarray:
        self.force_n = self.phi * self.force_n + self.gain * self.rng.standard_normal(
            self.force_n.shape
        )
        return self.force_n
