"""A piecewise cubic given by its values and slopes at the knots (cubic Hermite form).

The plan's q_i(t) is scipy's C² CubicSpline; a cubic on an interval is fixed by its end
values and end slopes, so the spline's values and first derivatives at the knots give back
the same polynomials. Kept as those arrays, a plan is evaluated with numpy alone: the
processes that only fly a plan (every agent) do not import scipy's interpolation and
optimisation packages (about a second of CPU at each start), and a plan loaded from the
cache is the same arrays in every process, so every process evaluates it alike."""

from __future__ import annotations

import numpy as np


class HermiteCubic:
    """y(t) through (t_k, y_k) with slopes dy_k; y_k of any shape (K, ...). Past the ends it
    continues the end intervals' cubics (as scipy's splines extrapolate)."""

    def __init__(self, t: np.ndarray, y: np.ndarray, dy: np.ndarray):
        self.t = np.asarray(t, float)
        self.y = np.asarray(y, float)
        self.dy = np.asarray(dy, float)
        if self.t.ndim != 1 or self.t.shape[0] < 2 or np.any(np.diff(self.t) <= 0):
            raise ValueError("knots: at least two, strictly increasing")
        if self.y.shape != self.dy.shape or self.y.shape[0] != self.t.shape[0]:
            raise ValueError(f"values {self.y.shape} and slopes {self.dy.shape} per knot")

    def __call__(self, t, nu: int = 0) -> np.ndarray:
        """The nu-th derivative (0, 1 or 2) at t (a scalar, or an array of times)."""
        t = np.asarray(t, float)
        k = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, self.t.shape[0] - 2)
        h = self.t[k + 1] - self.t[k]
        s = (t - self.t[k]) / h
        extra = (1,) * (self.y.ndim - 1)  # broadcast the per-time factors over y's shape
        h, s = np.reshape(h, h.shape + extra), np.reshape(s, s.shape + extra)
        y0, y1, m0, m1 = self.y[k], self.y[k + 1], self.dy[k] * h, self.dy[k + 1] * h
        return _derivative(nu, s, s**2, _cubes(s) if nu == 0 else None, y0, y1, m0, m1, h)

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y, y', y'') at one time: what three calls of `self(t_s, nu)` give, bit for bit
        (the same operations on the same numbers), in a fraction of their time (an agent
        samples its reference at every tick; three calls with numpy's small-array overheads
        were 0.15 ms of it)."""
        t, knots = float(t_s), self.t
        k = min(max(int(np.searchsorted(knots, t, side="right")) - 1, 0), knots.shape[0] - 2)
        t0 = float(knots[k])
        h = float(knots[k + 1]) - t0
        s = (t - t0) / h
        s2, s3 = s * s, s**3  # as `__call__` takes them: a square, and the C library's pow
        y0, y1, m0, m1 = self.y[k], self.y[k + 1], self.dy[k] * h, self.dy[k + 1] * h
        return tuple(_derivative(nu, s, s2, s3, y0, y1, m0, m1, h) for nu in (0, 1, 2))

    def row_at(self, t_s: float, i: int) -> tuple[list[float], list[float], list[float]]:
        """(y, y', y'') of row i of a value (y[:, i], one row of y's second axis) at one
        time, as Python floats: `at(t_s)`'s row i bit for bit (the same operations, in the
        same order, on the same numbers). An agent's own reference is one row of the
        formation's: this takes under half the time of `at`, whose numpy calls on small
        arrays cost more than their arithmetic."""
        t, knots = float(t_s), self.t
        k = min(max(int(np.searchsorted(knots, t, side="right")) - 1, 0), knots.shape[0] - 2)
        t0 = float(knots[k])
        h = float(knots[k + 1]) - t0
        s = (t - t0) / h
        s2, s3 = s * s, s**3
        y0, y1 = self.y[k, i].tolist(), self.y[k + 1, i].tolist()
        m0 = [d * h for d in self.dy[k, i].tolist()]
        m1 = [d * h for d in self.dy[k + 1, i].tolist()]
        c0, c1, c2, c3 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
        d0, d1, d2 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, 3 * s2 - 2 * s
        e0, e1, e2, hh = 12 * s - 6, 6 * s - 4, 6 * s - 2, h * h
        rows = range(len(y0))
        pos = [c0 * y0[a] + c1 * m0[a] + c2 * y1[a] + c3 * m1[a] for a in rows]
        vel = [(d0 * (y0[a] - y1[a]) + d1 * m0[a] + d2 * m1[a]) / h for a in rows]
        acc = [(e0 * (y0[a] - y1[a]) + e1 * m0[a] + e2 * m1[a]) / hh for a in rows]
        return pos, vel, acc


def _cubes(s: np.ndarray) -> np.ndarray:
    """s³ of each element by the C library's pow, as `at` takes it of a Python float. numpy's
    own power of an array is SIMD code on some CPUs (AVX-512: about one result in twenty
    differs in its last bit), which would make a plan's values depend on the machine and
    differ from `at`'s."""
    return np.array([x**3 for x in s.ravel().tolist()]).reshape(s.shape)


def _derivative(nu: int, s, s2, s3, y0, y1, m0, m1, h):
    """The cubic Hermite piece's nu-th derivative at s in [0, 1] of an interval h long (end
    values y0, y1, end slopes times h m0, m1); s2, s3 = s squared and cubed."""
    if nu == 0:
        return (
            (2 * s3 - 3 * s2 + 1) * y0
            + (s3 - 2 * s2 + s) * m0
            + (-2 * s3 + 3 * s2) * y1
            + (s3 - s2) * m1
        )
    if nu == 1:
        return (
            (6 * s2 - 6 * s) * (y0 - y1) + (3 * s2 - 4 * s + 1) * m0 + (3 * s2 - 2 * s) * m1
        ) / h
    if nu == 2:
        return ((12 * s - 6) * (y0 - y1) + (6 * s - 4) * m0 + (6 * s - 2) * m1) / (h * h)
    raise ValueError(f"derivative order {nu}: 0, 1 or 2")
