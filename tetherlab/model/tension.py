"""Available tension of one tether, limited by the thrust of the UAV holding it (paper section 2.2).

Every function is vectorised over tethers: `q` is (N, 3) unit vectors from the payload to the
UAV, masses and thrust limits broadcast against N. Frame F0, z up.
"""

from __future__ import annotations

import numpy as np

GRAVITY_M_S2 = 9.81
GRAVITY_VEC_M_S2 = np.array([0.0, 0.0, -GRAVITY_M_S2])


def tension_max(
    q: np.ndarray,
    uav_mass_kg: float | np.ndarray,
    thrust_max_n: float | np.ndarray,
    uav_accel_m_s2: np.ndarray | None = None,
    disturbance_accel_m_s2: np.ndarray | None = None,
) -> np.ndarray:
    """Largest tension each UAV can hold along q at full thrust: eq. 7, or eq. 9 with a known
    disturbance d_i (given as d_i / m_i). Quasi-static (eq. 8) when both are None.

    The larger root of eq. 6. Where the UAV cannot hold the tether direction at all (the
    discriminant is negative: its thrust cannot even cancel the sideways part of m_i ã_i) the
    result is NaN.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    a = np.broadcast_to(GRAVITY_VEC_M_S2, q.shape).copy()
    if uav_accel_m_s2 is not None:
        a = a - np.asarray(uav_accel_m_s2, dtype=float)
    if disturbance_accel_m_s2 is not None:
        a = a + np.asarray(disturbance_accel_m_s2, dtype=float)
    m = np.asarray(uav_mass_kg, dtype=float)
    f = np.asarray(thrust_max_n, dtype=float)
    aq = np.einsum("ij,ij->i", a, q)
    aa = np.einsum("ij,ij->i", a, a)
    disc = f**2 + m**2 * (aq**2 - aa)
    with np.errstate(invalid="ignore"):
        return m * aq + np.where(disc >= 0.0, np.sqrt(np.maximum(disc, 0.0)), np.nan)


def tension_max_worst_case(
    n_tethers: int,
    uav_mass_kg: float | np.ndarray,
    thrust_max_n: float | np.ndarray,
    disturbance_bound_m_s2: float,
    uav_accel_m_s2: np.ndarray | None = None,
) -> np.ndarray:
    """Tension each UAV can hold whatever the direction of a bounded disturbance: eq. 12, a
    bound below the exact worst case (`tension_max_exact_worst_case`); the planner uses it,
    as the paper does.

    Eq. 12 is f_max - ||m g̃||; we take ||g̃|| at its largest, ||g|| + d̃ (Assumption 1), so the
    bound holds for a disturbance in any direction. With a formation acceleration r̈ the same
    argument gives f_max - m (||g - r̈|| + d̃). It does not depend on the tether direction.
    """
    a = GRAVITY_VEC_M_S2 - (0.0 if uav_accel_m_s2 is None else np.asarray(uav_accel_m_s2, float))
    a_norm = np.linalg.norm(np.atleast_2d(a), axis=1)
    m = np.asarray(uav_mass_kg, dtype=float)
    f = np.asarray(thrust_max_n, dtype=float)
    return np.broadcast_to(f - m * (a_norm + disturbance_bound_m_s2), (n_tethers,)).astype(float)


def tension_max_exact_worst_case(
    q: np.ndarray,
    uav_mass_kg: float,
    thrust_max_n: float,
    disturbance_bound_m_s2: float,
    uav_accel_m_s2: np.ndarray | None = None,
) -> np.ndarray:
    """The smallest eq. 9 tension over every disturbance ||d_i / m_i|| <= d̃: what eq. 12
    bounds from below. Eq. 9 is T = m s + sqrt(f² - m² p²) with s = ã·q and p = |ã - s q|
    (ã = g - r̈ + d / m): it grows with s and falls with p, so the worst d lies on the
    sphere and in the plane of q and a's part across q; one angle φ is left,
    d = d̃ (cos φ q + sin φ e), a one-dimensional minimisation (a 1° grid, then scipy's
    bounded Brent around the grid's best). NaN where some disturbance of the ball leaves the
    UAV unable to hold the direction at all. It reduces to eq. 7 (eq. 8 quasi-statically)
    at d̃ = 0, where eq. 12 does not: at 60°, 1 kg, 20 N it is 13.20 N against 10.19 N."""
    from scipy.optimize import minimize_scalar

    q = np.atleast_2d(np.asarray(q, dtype=float))
    a = np.broadcast_to(GRAVITY_VEC_M_S2, q.shape).copy()
    if uav_accel_m_s2 is not None:
        a = a - np.asarray(uav_accel_m_s2, dtype=float)
    m, f, dd = float(uav_mass_kg), float(thrust_max_n), float(disturbance_bound_m_s2)
    out = np.empty(len(q))
    for k in range(len(q)):
        a_q = float(a[k] @ q[k])
        a_p = float(np.linalg.norm(a[k] - a_q * q[k]))

        def tension(phi, a_q=a_q, a_p=a_p):
            s = a_q + dd * np.cos(phi)
            p = a_p + dd * np.sin(phi)  # |.| is p's: sin φ < 0 turns it back
            disc = f * f - m * m * p * p
            return np.where(disc >= 0, m * s + np.sqrt(np.maximum(disc, 0.0)), -np.inf)

        grid = np.linspace(-np.pi, np.pi, 361)
        values = tension(grid)
        if not np.all(np.isfinite(values)):
            out[k] = np.nan
            continue
        j = int(np.argmin(values))
        step = grid[1] - grid[0]
        best = minimize_scalar(
            lambda x: float(tension(x)),
            bounds=(grid[j] - step, grid[j] + step),
            method="bounded",
            options={"xatol": 1e-10},
        )
        out[k] = min(float(best.fun), float(values[j]))
    return out


def thrust_for_tension(
    tension_vec_n: np.ndarray,
    uav_mass_kg: float | np.ndarray,
    uav_accel_m_s2: np.ndarray | None = None,
) -> np.ndarray:
    """Thrust magnitude f_i that UAV i needs to hold tension vector T_i q_i while accelerating
    (eq. 2 with d_i = 0): f_i = || m_i (r̈_i - g) + T_i q_i ||, the left side of eq. 5."""
    t = np.atleast_2d(np.asarray(tension_vec_n, dtype=float))
    acc = 0.0 if uav_accel_m_s2 is None else np.asarray(uav_accel_m_s2, dtype=float)
    m = np.asarray(uav_mass_kg, dtype=float).reshape(-1, 1) if np.ndim(uav_mass_kg) else uav_mass_kg
    return np.linalg.norm(m * (acc - GRAVITY_VEC_M_S2) + t, axis=1)
