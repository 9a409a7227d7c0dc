"""Fixed-time extended state observer (paper eq. 35), one UAV, three axes at once.

    x̂' = v̂ − γ11 θ sig^α11(e) − γ12 (1−θ) sig^α12(e)
    v̂' = u + ξ̂ − γ21 θ sig^α21(e) − γ22 (1−θ) sig^α22(e)
    ξ̂' = −γ31 θ sign(e) − γ32 (1−θ) sig^α32(e),      e = x̂ − r,  θ = 0 for t ≤ t_u else 1

ξ̂ estimates ξ = −T q / m + d / m of eq. 34: the tether's pull and the disturbance.

Exponents. Section 5 gives α11 = 0.9 and α12 = 1.1 and not the others; we complete each
branch as a homogeneous chain, α_i = i α_1 − (i − 1) (so α21 = 0.8, α22 = 1.2, α32 = 1.3), and
keep eq. 35's sign(e) in the third equation of the θ branch. The chain holds section 4's set
too: α11 = 2/3 gives its α21 = 1/3 (Levant's differentiator; outdoor.toml, docs/agents.md).

Discretisation. The agent samples at 10 Hz (T = 0.1 s). Explicit Euler of eq. 35 at that
step chatters (sign: ξ̂ jumps by γ31 T = 5 m/s²) or diverges, even with sub-steps: the finite-
time branch's gain near e = 0 is unbounded. We use the implicit (backward) Euler scheme of
Brogliato and Polyakov for set-valued sliding terms, with the command u held over the step
(as the autopilot holds it):

    ξ̂+ = ξ̂ − T γ3 s,                        s ∈ S(e+)  (S = Sign, or sig^a3 before t_u)
    v̂+ = v̂ + T (u + ξ̂+) − T γ2 sig^a2(e+)
    x̂+ = x̂ + T v̂+ − T γ1 sig^a1(e+),        e+ = x̂+ − r+

Substituting, each axis needs one scalar inclusion for e+,
e+ + T γ1 sig^a1(e+) + T² γ2 sig^a2(e+) + T³ γ3 S(e+) ∋ w, w = x̂ + T v̂ + T² (u + ξ̂) − r+,
whose left side is monotone: e+ = 0 whenever |w| ≤ T³ γ3 (the chattering-free sliding case),
otherwise bisection finds it. No chattering, and for a constant ξ the fixed point has ξ̂ = ξ
exactly. Backward Euler makes v̂ the step's mean velocity (r+ − r) / T; the velocity at the
sample is v̂ + T/2 (u + ξ̂), which is what `velocity` returns and eq. 37 uses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def sig(e, alpha: float):
    """sig^α(e) = |e|^α sign(e), componentwise."""
    return np.sign(e) * np.abs(e) ** alpha


@dataclass(frozen=True)
class EsoGains:
    g11: float = 5.0
    g21: float = 20.0
    g31: float = 50.0
    g12: float = 5.0
    g22: float = 20.0
    g32: float = 50.0
    a11: float = 0.9
    a12: float = 1.1
    t_u_s: float = 1.0  # θ switches from 0 to 1 here

    @property
    def a21(self) -> float:
        return 2 * self.a11 - 1

    @property
    def a22(self) -> float:
        return 2 * self.a12 - 1

    @property
    def a32(self) -> float:
        return 3 * self.a12 - 2

    def hurwitz(self) -> bool:
        """Condition (36) on the (1 − θ) gains."""
        a = np.array([[-self.g12, 1, 0], [-self.g22, 0, 1], [-self.g32, 0, 0]])
        return bool(np.all(np.linalg.eigvals(a).real < 0))


def _bisect_error(w, T, g1, a1, g2, a2, g3, a3, sign_branch, e_out):
    """Per axis, |e+| by at most 60 bisections on the increasing left side (0 at 0). Plain Python:
    an agent does not pay about a second of CPU at each start to import numba and load a
    compiled kernel. Bit for bit what the numba kernel it replaced gave (20,000 random
    cases). The gains' products are taken once, grouped as `T * g1 * mid**a1` groups them,
    and the bisection stops once its midpoint is one of its ends: from there no step can
    change it (the last ones, on adjacent floats, gave the same result)."""
    c3 = T**3 * g3
    k1, k2 = T * g1, T * T * g2
    for k in range(w.shape[0]):
        wk = float(w[k])
        mag = abs(wk)
        target = mag - c3 if sign_branch else mag  # for |e| > 0
        lo, hi = 0.0, max(target, 0.0)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            f = mid + k1 * mid**a1 + k2 * mid**a2
            if not sign_branch:
                f += c3 * mid**a3
            settled = mid == lo or mid == hi
            if f < target:
                lo = mid
            else:
                hi = mid
            if settled:
                break
        e = 0.5 * (lo + hi) if target > 0 else 0.0
        e_out[k] = e if wk > 0 else (-e if wk < 0 else 0.0)


def _solve_error(w, T, g1, a1, g2, a2, g3, a3):
    """The e+ of the implicit step, a3 = None meaning Sign. Returns (e, s), s = S(e+)."""
    w = np.ascontiguousarray(w, dtype=float)
    e = np.empty_like(w)
    _bisect_error(w, T, g1, a1, g2, a2, g3, 0.0 if a3 is None else a3, a3 is None, e)
    c3 = T**3 * g3
    s = (w - e - T * g1 * sig(e, a1) - T * T * g2 * sig(e, a2)) / c3
    return e, s


class FixedTimeEso:
    """Eq. 35 for one UAV, stepped once per agent sample (implicit Euler, module doc)."""

    def __init__(self, gains: EsoGains, period_s: float):
        if not gains.hurwitz():
            raise ValueError(
                "ESO gains violate condition (36): the (γ12, γ22, γ32) matrix is not Hurwitz"
            )
        self.g = gains
        self.period = period_s
        self.x: np.ndarray | None = None  # x̂
        self.v = np.zeros(3)  # v̂
        self.xi = np.zeros(3)  # ξ̂
        self.t: float | None = None
        self._u = np.zeros(3)
        self._T = period_s

    @property
    def velocity(self) -> np.ndarray:
        """The velocity estimate at the last sample (see the module doc)."""
        return self.v + 0.5 * self._T * (self._u + self.xi)

    def reset(self, pos, t_s: float = 0.0, vel=None, xi=None) -> None:
        self.t = t_s
        self.x = np.asarray(pos, float).copy()
        self.v = np.zeros(3) if vel is None else np.asarray(vel, float).copy()
        self.xi = np.zeros(3) if xi is None else np.asarray(xi, float).copy()

    def predict(self, t_s: float, u_held) -> None:
        """No sample at t_s (an outage): the step's prediction with ξ̂ held, no correction;
        the next sample's step starts from it."""
        if self.x is None or t_s <= self.t:
            return
        T = t_s - self.t
        u = np.asarray(u_held, float)
        self.v = self.v + T * (u + self.xi)
        self.x = self.x + T * self.v
        self._u, self._T, self.t = u, T, t_s

    def update(self, t_s: float, measured_pos, u_held) -> None:
        """Sample r(t_s) arrived; u_held is the command applied since the previous sample.
        Afterwards x̂, v̂, ξ̂ are the estimates at t_s."""
        r = np.asarray(measured_pos, float)
        if self.x is None:
            self.reset(r, t_s)
            return
        T = t_s - self.t
        if T <= 0:
            return
        g = self.g
        u = np.asarray(u_held, float)
        w = self.x + T * self.v + T * T * (u + self.xi) - r
        if self.t >= g.t_u_s:  # θ = 1: the finite-time branch
            g1, a1, g2, a2, g3, a3 = g.g11, g.a11, g.g21, g.a21, g.g31, None
        else:
            g1, a1, g2, a2, g3, a3 = g.g12, g.a12, g.g22, g.a22, g.g32, g.a32
        e, s = _solve_error(w, T, g1, a1, g2, a2, g3, a3)
        self.xi = self.xi - T * g3 * s
        self.v = self.v + T * (u + self.xi) - T * g2 * sig(e, a2)
        self.x = r + e
        self._u = u
        self._T = T
        self.t = t_s
