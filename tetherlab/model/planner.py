"""Tension distribution and UAV trajectory generation (paper section 3).

For each sample of the payload plan r_pd(t) we find tether tension vectors t_i = T_i q_i with

    sum_i t_i = ω_p = m_p (r̈_pd - g)                       (eqs. 22-23)
    ||m_i (r̈_i - g) + t_i|| <= f_max                        (T_i <= T_max(q_i): eq. 5, so eq. 7)
    ||t_i|| <= f_max - m_i (||g - r̈_i|| + d̃)               (eq. 12, only if a bound d̃ is set)
    ||t_i|| >= T_min                                          (eq. 4)
    q_i . q_j <= cos β  for i < j                             (collision avoidance, section 3)

and minimise sum_i ||t_i||^2 = sum_i T_i^2.

Decisions, and why:
- Objective. The paper's ||W T|| equals ||ω_p|| on the feasible set (its own equality
  constraint), so it selects nothing. sum T_i^2 is the usual minimum-tension choice of
  cable-robot tension distribution: it is smooth, strictly convex in t, and spreads the load.
- Variables are the tension vectors t_i (3N numbers) rather than (T_i, q_i): the balance is
  then linear, the objective quadratic and the thrust limit a convex quadratic, with exact
  gradients everywhere ||t_i|| > 0 (guaranteed by T_min > 0).
- The thrust limit is written on the UAV's thrust (eq. 5) instead of T_i <= T_max(q_i): the two
  are the same set (eq. 7 is the larger root of eq. 6), and this one is smooth.
- The UAV's acceleration r̈_i in the thrust limit is taken as the payload's r̈_pd (the
  formation's common acceleration, as in case four): r̈_i = r̈_pd + L_i q̈_i, and q̈_i is only
  known after planning. Plan.thrust_n reports the thrust with the true r̈_i.
- Heading. Rotating a hover formation about the vertical changes nothing, so the optimum is not
  unique. SLSQP is warm-started at a linear prediction from the two previous samples, and a
  proximal term ε sum ||t_i - t_i,pred||^2 (ε = 0.1) makes each sample's optimum unique and
  nearest that prediction: the formation's heading is continuous. Centring the proximal term
  on the prediction rather than on the previous sample removes its lag along smooth motion.
- Smoothness. q_i(t) is fitted with a C² cubic spline; ṙ_id, r̈_id come from its derivatives,
  so r̈_id, which eq. 37 feeds forward, is continuous. The plan keeps the spline as its values
  and slopes at the samples (model/spline.py), which a process that only flies the plan
  evaluates without scipy; scipy's optimiser and splines are imported only to solve and fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .formation import analyze_formation
from .spline import HermiteCubic
from .tension import GRAVITY_VEC_M_S2
from .trajectory import TrajectorySample

PROXIMAL_WEIGHT = 0.1
# A constraint is "violated" beyond this (N or N², the constraints' own units).
FEASIBILITY_TOL = 1e-6
SLSQP_LSQ_STOPPED = 3  # "More than 3*n iterations in LSQ subproblem"
NEAR_PAIR_FACTOR = 3.0  # pairs within 3 β at a sample's start are constrained from the start
NEAR_PAIR_ROUNDS = 5


class PlanInfeasible(Exception):
    """A sample of the payload plan cannot be held by the formation."""

    def __init__(self, t_s: float, constraint: str, capacity_margin_n: float):
        self.t_s, self.constraint, self.capacity_margin_n = t_s, constraint, capacity_margin_n
        super().__init__(
            f"t = {t_s:.3f} s: {constraint}; capacity margin there {capacity_margin_n:.4g} N"
        )


class PlanSolverStopped(PlanInfeasible):
    """The tension solver gave up on a sample with no constraint violated at its nominal
    formation: not shown infeasible, not solved either."""


@dataclass(frozen=True)
class FormationLimits:
    """What the planner must respect, per UAV arrays of length N."""

    uav_mass_kg: np.ndarray
    thrust_max_n: np.ndarray
    tension_min_n: np.ndarray
    tether_length_m: np.ndarray
    payload_mass_kg: float
    min_tether_angle_rad: float
    disturbance_bound_m_s2: float | None = None
    # Weight w of w Σ ||T_i - T_i°||², T° the least-norm tensions along the nominal
    # directions for the sample's wrench: it keeps the formation's shape. 0: Σ T² alone
    # (which, for N = 2, tilts the pair until one UAV carries the payload).
    hold_weight: float = 0.0

    @property
    def n(self) -> int:
        return self.uav_mass_kg.shape[0]


@dataclass(frozen=True)
class Plan:
    """Planned tensions and UAV trajectories. Arrays are (T, N, ...) in F0, z up."""

    payload: TrajectorySample
    tension_n: np.ndarray  # (T, N)
    directions: np.ndarray  # (T, N, 3) q_i
    uav_pos_m: np.ndarray  # (T, N, 3) r_id
    uav_vel_m_s: np.ndarray  # (T, N, 3) ṙ_id
    uav_acc_m_s2: np.ndarray  # (T, N, 3) r̈_id
    thrust_n: np.ndarray  # (T, N) ||m_i (r̈_id - g) + T_i q_i||
    iterations: np.ndarray  # (T,) SLSQP iterations per sample
    tension_vec_n: np.ndarray  # (T, N, 3) T_i q_i as solved (what `solved` takes back)
    q_rate: np.ndarray  # (T, N, 3) q̇_i at the samples, of the spline fitted to q_i
    _q_spline: HermiteCubic  # q(t) from the samples' q_i and q̇_i, between samples
    tether_length_m: np.ndarray

    @property
    def t_s(self) -> np.ndarray:
        return self.payload.t_s

    def uav_reference(self, t_s: float, payload_ref: TrajectorySample) -> tuple:
        """(r_id, ṙ_id, r̈_id), each (N, 3), at time t from the spline and the payload's
        reference at that time (for agents sampling at their own rate)."""
        L = self.tether_length_m[:, None]
        q, dq, ddq = self._q_spline.at(t_s)
        return (
            payload_ref.pos_m[0] + L * q,
            payload_ref.vel_m_s[0] + L * dq,
            payload_ref.acc_m_s2[0] + L * ddq,
        )

    def uav_reference_row(self, t_s: float, payload_ref: TrajectorySample, i: int) -> tuple:
        """Row i of `uav_reference` (UAV i + 1's r_id, ṙ_id, r̈_id, each (3,)), bit for bit,
        without the other UAVs' rows: what an agent samples at each tick."""
        L = float(self.tether_length_m[i])
        q, dq, ddq = self._q_spline.row_at(t_s, i)
        p, v, a = (
            x[0].tolist() for x in (payload_ref.pos_m, payload_ref.vel_m_s, payload_ref.acc_m_s2)
        )
        return (
            np.array([p[k] + L * q[k] for k in range(3)]),
            np.array([v[k] + L * dq[k] for k in range(3)]),
            np.array([a[k] + L * ddq[k] for k in range(3)]),
        )


class _Sample:
    """Objective and constraints of one sample, with analytic gradients.

    `pair_rows_as_cosines`: the pair constraints as cos β - q_i . q_j (dimensionless) rather
    than cos β ||t_i|| ||t_j|| - t_i . t_j (N²): the same set. The product form is the one the
    shipped plans were solved with; `consider_pairs` constrains a subset of the pairs."""

    def __init__(self, lim: FormationLimits, pair_rows_as_cosines: bool = False):
        self.lim = lim
        self.cosines = pair_rows_as_cosines
        n = lim.n
        self.n = n
        self.all_i, self.all_j = np.triu_indices(n, k=1)
        self.cos_beta = np.cos(lim.min_tether_angle_rad)
        self.eq_jac = np.tile(np.eye(3), (1, n))
        self.omega = np.zeros(3)
        self.prev = np.zeros(3 * n)
        self.uav_load = np.zeros((n, 3))  # m_i (r̈_i - g)
        self.t_abs_max = None
        self.thrust_max_sq = lim.thrust_max_n**2
        self.tension_min_sq = lim.tension_min_n**2
        self.consider_pairs(np.ones(self.all_i.shape[0], dtype=bool))

    def consider_pairs(self, chosen: np.ndarray) -> None:
        """Constrain only the pairs `chosen` (a mask over all N (N - 1) / 2)."""
        n = self.n
        self.i, self.j = self.all_i[chosen], self.all_j[chosen]
        rows = 2 * n + self.i.shape[0] + (n if self.lim.disturbance_bound_m_s2 is not None else 0)
        self._ineq_out = np.empty(rows)
        self._jac = np.zeros((rows, n, 3))

    def pair_cosines(self, x) -> np.ndarray:
        """q_i . q_j of all pairs."""
        t = x.reshape(-1, 3)
        q = t / np.linalg.norm(t, axis=1)[:, None]
        return (q[self.all_i] * q[self.all_j]).sum(axis=1)

    def set(self, omega: np.ndarray, uav_acc: np.ndarray, prev: np.ndarray, nominal=None) -> None:
        lim = self.lim
        self.omega = omega
        self.prev = prev
        self.nominal = prev if nominal is None else nominal
        self.uav_load = lim.uav_mass_kg[:, None] * (uav_acc - GRAVITY_VEC_M_S2)
        if lim.disturbance_bound_m_s2 is not None:
            a = np.linalg.norm(GRAVITY_VEC_M_S2 - uav_acc)
            self.t_abs_max = lim.thrust_max_n - lim.uav_mass_kg * (a + lim.disturbance_bound_m_s2)

    def fun(self, x):
        d, h = x - self.prev, x - self.nominal
        return x @ x + PROXIMAL_WEIGHT * (d @ d) + self.lim.hold_weight * (h @ h)

    def grad(self, x):
        return (
            2.0 * x
            + 2.0 * PROXIMAL_WEIGHT * (x - self.prev)
            + 2.0 * self.lim.hold_weight * (x - self.nominal)
        )

    def eq(self, x):
        return x.reshape(-1, 3).sum(axis=0) - self.omega

    def eq_grad(self, x):
        return self.eq_jac

    def ineq(self, x):
        t = x.reshape(-1, 3)
        f = t + self.uav_load
        tt = (t * t).sum(axis=1)
        nrm = np.sqrt(tt)
        n, m = self.n, self.i.shape[0]
        out = self._ineq_out
        out[:n] = self.thrust_max_sq - (f * f).sum(axis=1)
        out[n : 2 * n] = tt - self.tension_min_sq
        out[2 * n : 2 * n + m] = self.cos_beta * nrm[self.i] * nrm[self.j] - (
            t[self.i] * t[self.j]
        ).sum(axis=1)
        if self.cosines:
            out[2 * n : 2 * n + m] /= nrm[self.i] * nrm[self.j]
        if self.t_abs_max is not None:
            out[2 * n + m :] = self.t_abs_max**2 - tt
        return out.copy()

    def ineq_grad(self, x):
        # Rows: n thrust limits, n T_min, m tether pairs, (n eq. 12 limits); columns 3N.
        n, m = self.n, self.i.shape[0]
        t = x.reshape(-1, 3)
        nrm = np.sqrt((t * t).sum(axis=1))
        jac = self._jac  # (rows, n, 3); the zero pattern changes only with the pairs
        diag = np.arange(n)
        jac[diag, diag] = -2.0 * (t + self.uav_load)
        jac[n + diag, diag] = 2.0 * t
        ti, tj = t[self.i], t[self.j]
        ni, nj = nrm[self.i][:, None], nrm[self.j][:, None]
        k = 2 * n + np.arange(m)
        if self.cosines:  # d(-q_i . q_j)/dt_i = -(q_j - (q_i . q_j) q_i) / ||t_i||
            qi, qj = ti / ni, tj / nj
            c = (qi * qj).sum(axis=1)[:, None]
            jac[k, self.i] = (c * qi - qj) / ni
            jac[k, self.j] = (c * qj - qi) / nj
        else:
            jac[k, self.i] = self.cos_beta * nj * ti / ni - tj
            jac[k, self.j] = self.cos_beta * ni * tj / nj - ti
        if self.t_abs_max is not None:
            jac[2 * n + m + diag, diag] = -2.0 * t
        return jac.reshape(jac.shape[0], 3 * n).copy()

    def worst_violation(self, x) -> tuple[float, str]:
        """The most violated constraint (amount in the constraint's own units) and its name."""
        lim = self.lim
        t = x.reshape(-1, 3)
        tension = np.linalg.norm(t, axis=1)
        thrust = np.linalg.norm(t + self.uav_load, axis=1)
        cands = []
        for a in range(self.n):
            cands.append(
                (
                    thrust[a] - lim.thrust_max_n[a],
                    f"UAV {a + 1} needs {thrust[a]:.3f} N of thrust, f_max is "
                    f"{lim.thrust_max_n[a]:.3f} N (T_max of eq. 7 exceeded)",
                )
            )
            cands.append(
                (
                    lim.tension_min_n[a] - tension[a],
                    f"tether {a + 1} tension {tension[a]:.3f} N below T_min "
                    f"{lim.tension_min_n[a]:.3f} N",
                )
            )
            if self.t_abs_max is not None:
                cands.append(
                    (
                        tension[a] - self.t_abs_max[a],
                        f"tether {a + 1} tension {tension[a]:.3f} N above eq. 12's worst-case "
                        f"T_max {self.t_abs_max[a]:.3f} N",
                    )
                )
        q = t / np.maximum(tension, 1e-12)[:, None]
        for a, b in zip(self.all_i, self.all_j, strict=True):
            ang = np.degrees(np.arccos(np.clip(q[a] @ q[b], -1, 1)))
            beta = np.degrees(self.lim.min_tether_angle_rad)
            cands.append(
                (
                    np.radians(beta - ang),
                    f"tethers {a + 1} and {b + 1} are {ang:.2f}° apart, below β = {beta:.2f}°",
                )
            )
        err = np.linalg.norm(self.eq(x))
        cands.append((err, f"tensions cannot balance the payload (residual {err:.3g} N)"))
        return max(cands, key=lambda c: c[0])


def initial_tension_vectors(directions: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Least-norm tensions along fixed directions with W T = ω (the warm start)."""
    T = np.linalg.lstsq(directions.T, omega, rcond=None)[0]
    return directions * T[:, None]


def plan_tensions(
    payload: TrajectorySample,
    limits: FormationLimits,
    initial_directions: np.ndarray,
    progress=None,
    solved: tuple[np.ndarray, np.ndarray] | None = None,
    q_rate: np.ndarray | None = None,
) -> Plan:
    """Solve the tension distribution at every sample of `payload`, warm-started along it.
    `progress(done, total)`, if given, is called after each sample.

    `solved`: (tension_vec_n, iterations) of the first K samples of an earlier plan of the
    same problem (Plan.tension_vec_n, Plan.iterations). They are kept and the search goes
    on after them: from the third sample on, a sample's start depends only on the two
    solved before it, so the plan is the one solved from the first sample, bit for bit.
    `q_rate`: Plan.q_rate of a plan of exactly these samples, when `solved` covers them all
    (the spline is then not fitted again).

    Raises PlanInfeasible naming the first sample that cannot be held.
    """
    lim = limits
    n_t, n = payload.t_s.shape[0], lim.n
    prob, near = _Sample(lim), _Sample(lim, pair_rows_as_cosines=True)
    omega_all = lim.payload_mass_kg * (payload.acc_m_s2 - GRAVITY_VEC_M_S2)
    q0 = np.asarray(initial_directions, float)
    x = initial_tension_vectors(q0, omega_all[0]).ravel()
    out = np.empty((n_t, n, 3))
    iters = np.empty(n_t, dtype=int)
    k_start = 0
    if solved is not None and solved[0].shape[0] >= 2:
        k_start = min(solved[0].shape[0], n_t)
        out[:k_start], iters[:k_start] = solved[0][:k_start], solved[1][:k_start]
        if progress is not None:
            progress(k_start, n_t)
    for k in range(k_start, n_t):
        # At the first two samples (before there is a prediction) repeat the proximal step
        # until it stops moving: the plan starts at an optimum, not on the way to one.
        repeats = 50 if k < 2 else 1
        if k >= 2:  # predict linearly along the trajectory: fewer iterations, less lag
            x = (2.0 * out[k - 1] - out[k - 2]).ravel()
        for _ in range(repeats):
            nominal = initial_tension_vectors(q0, omega_all[k]).ravel()
            prob.set(omega_all[k], payload.acc_m_s2[k], x.copy(), nominal)
            res = _slsqp(prob, x)
            if res.status == SLSQP_LSQ_STOPPED:
                near.set(omega_all[k], payload.acc_m_s2[k], x.copy(), nominal)
                res = _slsqp_near_pairs(near, x)
            # The balance is linear: put its tiny SLSQP residual back evenly (exact).
            xk = (res.x.reshape(-1, 3) - prob.eq(res.x) / n).ravel()
            moved = np.abs(xk - x).max()
            x = xk
            if moved < 1e-10:
                break
        if not res.success or prob.ineq(x).min() < -FEASIBILITY_TOL:
            # Named at the nominal formation, not at SLSQP's last iterate: where an infeasible
            # search stops moved between machines (28.757 N in CI, 28.528 N here, with scipy
            # 1.16 and 1.17 alike), what the nominal needs does not.
            amount, what = prob.worst_violation(nominal)
            if amount <= FEASIBILITY_TOL:  # nothing violated: the solver gave up, say so
                raise _infeasible(
                    payload,
                    lim,
                    k,
                    nominal,
                    f"the tension solver (SLSQP) stopped: {res.message} (status {res.status},"
                    f" {res.nit} iteration(s)); no constraint is violated at the nominal "
                    "formation",
                    PlanSolverStopped,
                )
            raise _infeasible(payload, lim, k, nominal, f"at the nominal formation, {what}")
        out[k] = x.reshape(n, 3)
        iters[k] = res.nit
        if progress is not None:
            progress(k + 1, n_t)
    if k_start < n_t or (q_rate is not None and q_rate.shape != out.shape):
        q_rate = None
    return _assemble(payload, lim, out, iters, q_rate)


def _slsqp(prob: _Sample, x: np.ndarray):
    from scipy.optimize import minimize

    return minimize(
        prob.fun,
        x,
        jac=prob.grad,
        constraints=(
            {"type": "eq", "fun": prob.eq, "jac": prob.eq_grad},
            {"type": "ineq", "fun": prob.ineq, "jac": prob.ineq_grad},
        ),
        method="SLSQP",
        options={"ftol": 1e-10, "maxiter": 200},
    )


def _slsqp_near_pairs(prob: _Sample, x: np.ndarray):
    """The sample solved with only the pairs of tethers that come near each other.

    Beyond about 30 UAVs (435 pairs on 90 unknowns) SLSQP's least-squares subproblem stops
    after its 3 n iterations (status 3) with every pair constrained. Of a formation's pairs
    only neighbours come near β; the others stay far apart between two samples. So: the pairs
    within NEAR_PAIR_FACTOR β at the start, as cosines; after the solve every pair is checked,
    and one violated joins them and the sample is solved again. The set solved is the full
    problem's wherever the answer holds every pair."""
    cos_near = np.cos(min(np.pi, NEAR_PAIR_FACTOR * prob.lim.min_tether_angle_rad))
    chosen = prob.pair_cosines(x) > cos_near
    for _ in range(NEAR_PAIR_ROUNDS):
        prob.consider_pairs(chosen)
        res = _slsqp(prob, x)
        violated = prob.pair_cosines(res.x) > prob.cos_beta + FEASIBILITY_TOL
        if not (violated & ~chosen).any():
            break
        chosen |= violated
    return res


def _infeasible(payload, lim, k, x, what, kind=PlanInfeasible) -> PlanInfeasible:
    t = x.reshape(-1, 3)
    q = t / np.maximum(np.linalg.norm(t, axis=1), 1e-12)[:, None]
    fa = analyze_formation(
        q,
        lim.uav_mass_kg,
        lim.thrust_max_n,
        lim.payload_mass_kg,
        lim.tension_min_n,
        accel_m_s2=payload.acc_m_s2[k],
        disturbance_bound_m_s2=lim.disturbance_bound_m_s2,
    )
    return kind(float(payload.t_s[k]), what, fa.capacity_margin_n)


def _assemble(payload: TrajectorySample, lim: FormationLimits, tvec, iters, q_rate=None) -> Plan:
    tension = np.linalg.norm(tvec, axis=2)
    q = tvec / tension[:, :, None]
    L = lim.tether_length_m[None, :, None]
    if payload.t_s.shape[0] >= 2:
        if q_rate is None:  # fitted here: scipy's not-a-knot C² spline through q_i
            from scipy.interpolate import CubicSpline

            q_rate = CubicSpline(payload.t_s, q, axis=0)(payload.t_s, 1)
        spline = HermiteCubic(payload.t_s, q, q_rate)
        dq, ddq = q_rate, spline(payload.t_s, 2)
    else:  # one sample: a constant formation
        q_rate = np.zeros_like(q)
        spline = HermiteCubic(
            [payload.t_s[0], payload.t_s[0] + 1.0],
            np.stack([q[0], q[0]]),
            np.zeros((2,) + q.shape[1:]),
        )
        dq = ddq = q_rate
    pos = payload.pos_m[:, None, :] + L * q
    vel = payload.vel_m_s[:, None, :] + L * dq
    acc = payload.acc_m_s2[:, None, :] + L * ddq
    thrust = np.linalg.norm(
        lim.uav_mass_kg[None, :, None] * (acc - GRAVITY_VEC_M_S2) + tvec, axis=2
    )
    return Plan(
        payload,
        tension,
        q,
        pos,
        vel,
        acc,
        thrust,
        iters,
        tvec,
        q_rate,
        spline,
        lim.tether_length_m,
    )
