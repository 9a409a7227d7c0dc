"""A formation: tether directions, what each UAV can pull, and the payload's wrench margin.

Glues eqs. 7-12 (available tension) to eqs. 13-21 (wrench set, capacity margin, maximum
payload acceleration) for one instant of a formation moving with a common acceleration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tension import GRAVITY_VEC_M_S2, tension_max, tension_max_worst_case
from .wrench import Zonotope, capacity_margin, max_accel_along, wrench_set


def tether_directions(inclination_rad, azimuth_rad) -> np.ndarray:
    """Unit vectors q_i (payload -> UAV), inclination from +z, azimuth from +x toward +y."""
    th = np.asarray(inclination_rad, dtype=float)
    az = np.asarray(azimuth_rad, dtype=float)
    return np.stack([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), np.cos(th)], axis=-1)


def planar_tether_directions(signed_inclination_rad) -> np.ndarray:
    """3-D unit vectors in the vertical x-z plane, inclination from +z, positive toward +x."""
    th = np.asarray(signed_inclination_rad, dtype=float)
    return np.stack([np.sin(th), np.zeros_like(th), np.cos(th)], axis=-1)


PLANAR_AXES = [0, 2]  # the x-z task space of a planar formation


@dataclass(frozen=True)
class FormationAnalysis:
    """Everything eqs. 7-21 say about one formation at one instant. Forces in N."""

    directions: np.ndarray  # (N, 3) q_i in F0
    planar: bool
    tension_min_n: np.ndarray  # (N,)
    tension_max_n: np.ndarray  # (N,) NaN where the UAV cannot hold the direction
    wrench_point_n: np.ndarray  # (d,) m_p (r̈_p - g) in the task space
    zonotope: Zonotope | None  # None when the tension space is empty
    capacity_margin_n: float  # -inf when the tension space is empty
    max_payload_accel_m_s2: float  # in every direction (eq. 21): max(γ, 0) / m_p
    reason: str | None  # why the set is degenerate or empty, else None

    @property
    def feasible(self) -> bool:
        """The payload's required wrench lies strictly inside a full-dimensional wrench set."""
        return self.reason is None and self.capacity_margin_n > 0.0

    @property
    def n_facets(self) -> int:
        return 0 if self.zonotope is None else self.zonotope.n_facets

    def task(self, v3: np.ndarray) -> np.ndarray:
        """A 3-D F0 vector in this analysis' task space."""
        v3 = np.asarray(v3, dtype=float)
        return v3[..., PLANAR_AXES] if self.planar else v3

    def max_accel_along(self, direction_3d: np.ndarray, payload_mass_kg: float) -> float:
        """Largest extra payload acceleration along a 3-D direction (in the plane if planar)."""
        if self.zonotope is None:
            return 0.0
        return max_accel_along(
            self.zonotope, self.wrench_point_n, self.task(direction_3d), payload_mass_kg
        )


def analyze_formation(
    directions: np.ndarray,
    uav_mass_kg: float | np.ndarray,
    thrust_max_n: float | np.ndarray,
    payload_mass_kg: float,
    tension_min_n: float | np.ndarray = 0.0,
    accel_m_s2: np.ndarray | None = None,
    disturbance_bound_m_s2: float | None = None,
    planar: bool = False,
) -> FormationAnalysis:
    """Analyse tethers with 3-D unit `directions` (N, 3) held by UAVs of the given mass and
    thrust, carrying a point payload, the whole formation accelerating at `accel_m_s2`.

    T_max is eq. 7 (eq. 8 when not accelerating); with a disturbance bound d̃ it is the
    worst case of eq. 12 instead (Remark 1: conservative, for disturbances of any direction).
    `planar` analyses the x-z task space (directions must lie in it).
    """
    q = np.atleast_2d(np.asarray(directions, dtype=float))
    n = q.shape[0]
    acc = np.zeros(3) if accel_m_s2 is None else np.asarray(accel_m_s2, dtype=float)
    if disturbance_bound_m_s2 is None:
        t_max = tension_max(q, uav_mass_kg, thrust_max_n, uav_accel_m_s2=acc)
    else:
        t_max = tension_max_worst_case(n, uav_mass_kg, thrust_max_n, disturbance_bound_m_s2, acc)
    t_min = np.broadcast_to(np.asarray(tension_min_n, dtype=float), (n,)).copy()
    w3 = payload_mass_kg * (acc - GRAVITY_VEC_M_S2)
    task_q = q[:, PLANAR_AXES] if planar else q
    point = w3[PLANAR_AXES] if planar else w3
    try:
        zono = wrench_set(task_q, t_min, t_max)
    except ValueError as err:
        return FormationAnalysis(q, planar, t_min, t_max, point, None, -np.inf, 0.0, str(err))
    margin = capacity_margin(zono, point)
    return FormationAnalysis(
        q,
        planar,
        t_min,
        t_max,
        point,
        zono,
        margin,
        max(margin, 0.0) / payload_mass_kg,
        zono.degenerate_reason,
    )
