"""Coupled UAV-tether-payload dynamics as plain functions on arrays (no I/O).

Bodies: N UAV rigid bodies (translation eq. 2, full rotation with the inertia tensor, of
which eq. 26 is the small-rate form) and a point-mass payload (eq. 1). Frames: world ENU
(z up), body FLU, quaternions [w, x, y, z] body -> world (see tetherlab/model/frames.py). Eq. 25's
matrix has typos (its (1,2) and (2,2) entries lack the c psi s theta terms); we use the
standard rotation of a unit quaternion instead.

Rotors: four per UAV in quad-X at (±l_theta, ±l_phi), numbered as ArduPilot numbers a quad-X
(1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW). Each rotor's state is
its normalised speed c in [0, 1]: thrust = (f_max / 4) c², drag torque = k_yaw * thrust against
its spin, and c follows its command with a first-order lag. Both input kinds (per-motor
commands, collective thrust + body torques) become speed commands (`rotor_command_*`).

Tethers: length constraints ||r_i - r_p|| = L_i by Udwadia-Kalaba (eq. 30) with Baumgarte
stabilisation (eqs. 32-33). With M diagonal and A of full row rank, eq. 30's
M^1/2 (A M^-1/2)^+ (b - A a) equals A^T (A M^-1 A^T)^-1 (b - A a), which is what we solve (an
|E| x |E| system). Tethers are unilateral: over the engaged ones (at full length) the
tensions solve the complementarity problem exactly (each pulls, or its length's acceleration
shortens it, never both; `solve_unilateral`, Murty's principal pivoting: the system is
positive definite, so the answer is unique), and a tether left out goes slack with tension
exactly 0; a slack tether that reaches L_i re-engages with an inelastic impulse
(`engage_tethers`). The step reports every transition.

Ground: a stiff spring-damper plane with regularised Coulomb friction under every body
(a UAV's contact point is its landing gear), and a levelling torque on a landed UAV.

Integrators: "rk4" (classic Runge-Kutta, the default) or "euler" (semi-implicit Euler),
with inputs held over the step (zero-order hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..model.frames_kernels import quat_to_rot_into

# Per-UAV parameter columns (array U, shape (N, NU)).
(
    U_MASS,
    U_JX,
    U_JY,
    U_JZ,
    U_TROTOR,
    U_TAU,
    U_KYAW,
    U_DRAG,
    U_GEAR,
    U_LEN,
    U_LPHI,
    U_LTH,
    U_FIXED,
    U_RDRAG,
    U_NODE_MASS,
    U_KSEG,
    U_CSEG,
    U_SEGLEN,
    U_LINE_CDD,
    U_ATT_X,
    U_ATT_Y,
    U_ATT_Z,
    U_BROKEN,
) = range(23)
NU = 23
# Global parameters (array G).
(
    G_MP,
    G_PDRAG,
    G_RHO,
    G_GRAV,
    G_GROUND_ON,
    G_GROUND_Z,
    G_GROUND_W,
    G_GROUND_ZETA,
    G_MU,
    G_ALPHA,
    G_BETA,
    G_BAUMGARTE,
    G_SEGMENTS,
    G_SUBSTEPS,
    G_TIED,  # 1: some tether is tied off its UAV's centre of mass (U_ATT_*)
) = range(15)
NG = 15

# Quad-X rotor geometry in units of (l_theta, l_phi), ArduPilot order, and spin (+1 = CW seen
# from above: its drag torque on the body is +z in FLU).
ROTOR_X_SIGN = np.array([1.0, -1.0, 1.0, -1.0])
ROTOR_Y_SIGN = np.array([-1.0, 1.0, 1.0, -1.0])
ROTOR_SPIN = np.array([-1.0, -1.0, 1.0, 1.0])  # 1, 2 CCW; 3, 4 CW

_V_EPS = 0.01  # m/s: friction regularisation
_LEVEL_W = 20.0  # rad/s: how briskly a landed UAV settles level
# The levelling torque scales with the ground's push in weights, capped: a hard landing
# pushes with hundreds of weights for a few ms, and a rate damping 2 _LEVEL_W s that large
# is beyond any explicit step (RK4 at 1 kHz is stable to 2 _LEVEL_W s dt < 2.78, s < 69): the
# body's rates then grew without bound and the state overflowed. The gear's torque is a
# model of legs settling, not of the impact, so it saturates at this many weights.
_LEVEL_MAX_WEIGHTS = 2.0


def layout(n: int, segments: int = 1) -> dict[str, slice]:
    """Where each part of the state vector lives: 17 N + 6 numbers, and with tethers of
    `segments` > 1 the positions then velocities of their N (segments - 1) interior nodes
    (tether by tether, from the UAV toward the payload)."""
    nodes = 3 * n * (segments - 1)
    base = 17 * n + 6
    return {
        "pos": slice(0, 3 * n),
        "vel": slice(3 * n, 6 * n),
        "quat": slice(6 * n, 10 * n),
        "omega": slice(10 * n, 13 * n),
        "rotor": slice(13 * n, 17 * n),
        "payload_pos": slice(17 * n, 17 * n + 3),
        "payload_vel": slice(17 * n + 3, 17 * n + 6),
        "node_pos": slice(base, base + nodes),
        "node_vel": slice(base + nodes, base + 2 * nodes),
    }


def state_size(n: int, segments: int = 1) -> int:
    return 17 * n + 6 + 6 * n * (segments - 1)


@njit(cache=True)
def _ground(z_contact, vel, mass, G, out):
    """Normal + friction force of the ground on a body whose contact point is at z_contact."""
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    if G[G_GROUND_ON] == 0.0:
        return 0.0
    pen = G[G_GROUND_Z] - z_contact
    if pen <= 0.0:
        return 0.0
    w = G[G_GROUND_W]
    fn = mass * (w * w * pen - 2.0 * G[G_GROUND_ZETA] * w * vel[2])
    if fn <= 0.0:
        return 0.0
    vt = np.sqrt(vel[0] * vel[0] + vel[1] * vel[1] + _V_EPS * _V_EPS)
    out[0] = -G[G_MU] * fn * vel[0] / vt
    out[1] = -G[G_MU] * fn * vel[1] / vt
    out[2] = fn
    return fn


@njit(cache=True)
def solve_in_place(A, b):
    """b <- A⁻¹ b for a symmetric positive definite A (the tethers' Delassus operator),
    destroying A's lower triangle: Cholesky, A = L Lᵀ, then two triangular solves, written
    out. numba's np.linalg.solve calls LAPACK, whose overhead on the handful of tethers of
    a formation was most of a solve's time (docs/vehicle-loop.md)."""
    n = b.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        d = math.sqrt(d)
        A[j, j] = d
        for i in range(j + 1, n):
            v = A[i, j]
            for k in range(j):
                v -= A[i, k] * A[j, k]
            A[i, j] = v / d
    for i in range(n):  # L y = b
        v = b[i]
        for k in range(i):
            v -= A[i, k] * b[k]
        b[i] = v / A[i, i]
    for i in range(n - 1, -1, -1):  # Lᵀ x = y
        v = b[i]
        for k in range(i + 1, n):
            v -= A[k, i] * b[k]
        b[i] = v / A[i, i]


@njit(cache=True)
def solve_unilateral(K, q, basis):
    """The tethers' complementarity problem, exactly: μ ≥ 0, w = K μ + q ≥ 0, μ·w = 0
    (μ_i = -λ_i, a taut tether's pull; w_i its length's acceleration beyond the constraint's,
    > 0 when the free motion would shorten it). K is positive definite (the Delassus
    operator A M⁻¹ Aᵀ of tethers with finite UAV masses), so the solution is unique, and
    Murty's least-index principal pivoting reaches it in finitely many steps from any
    start; `basis` (the tethers assumed taut) is the start and ends as the taut set.
    The greedy rule it replaces (drop the most pushing, never re-add) could end with every
    tether dropped where one stays taut. Returns μ."""
    n = q.shape[0]
    mu = np.zeros(n)
    for _ in range(1 << min(n, 20)):
        idx = np.flatnonzero(basis)
        mu[:] = 0.0
        if idx.shape[0] > 0:
            sub = np.empty((idx.shape[0], idx.shape[0]))
            rhs = np.empty(idx.shape[0])
            for a in range(idx.shape[0]):
                rhs[a] = -q[idx[a]]
                for b in range(idx.shape[0]):
                    sub[a, b] = K[idx[a], idx[b]]
            solve_in_place(sub, rhs)
            for a in range(idx.shape[0]):
                mu[idx[a]] = rhs[a]
        flip = -1
        for i in range(n):
            if basis[i]:
                if mu[i] < -1e-12 * (1.0 + abs(q[i])):
                    flip = i
                    break
            else:
                w = q[i]
                for j in range(n):
                    w += K[i, j] * mu[j]
                if w < -1e-12 * (1.0 + abs(q[i])):
                    flip = i
                    break
        if flip < 0:
            return mu
        basis[flip] = not basis[flip]
    return mu


@njit(cache=True, inline="always")
def _uav_rotation(y, n, i, r):
    """UAV i's quaternion (returned) and its rotation body -> world (into r)."""
    q0, q1, q2, q3 = (
        y[6 * n + 4 * i],
        y[6 * n + 4 * i + 1],
        y[6 * n + 4 * i + 2],
        y[6 * n + 4 * i + 3],
    )
    quat_to_rot_into(q0, q1, q2, q3, r)
    return q0, q1, q2, q3


@njit(cache=True)
def line_forces(y, n, U, G, wind, line_f, line_tau, dy, tension):
    """Tethers as lumped-mass lines (G_SEGMENTS = K > 1 segments, K - 1 interior nodes
    each): every segment a spring-damper that pulls and never pushes (axial stiffness
    U_KSEG, damping U_CSEG, rest length U_SEGLEN); the nodes carry the line's mass
    (U_NODE_MASS each), its weight, its drag and the ground's push. The line's first segment
    starts at the UAV's attachment point (U_ATT_*, body FLU) and ends the last at the
    payload. Fills line_f (N + 1, 3): the lines' pull on each UAV and on the payload, world;
    line_tau (N, 3): the pull's moment on each UAV about its centre of mass, body; the
    nodes' part of dy; tension (N,): each line's at its UAV."""
    segs = int(G[G_SEGMENTS])
    m_nodes = segs - 1
    g = G[G_GRAV]
    rho = G[G_RHO]
    pp = 17 * n
    base = 17 * n + 6
    vbase = base + 3 * n * m_nodes
    r = np.empty((3, 3))
    tmp = np.empty(3)
    nv = np.empty(3)
    pts = np.empty((segs + 1, 3))  # the line's points: attachment, nodes, payload
    vels = np.empty((segs + 1, 3))
    nf = np.empty((segs + 1, 3))  # force on each point (the ends' too)
    for a in range(3):
        line_f[n, a] = 0.0
    for i in range(n):
        _uav_rotation(y, n, i, r)
        ox, oy, oz = U[i, U_ATT_X], U[i, U_ATT_Y], U[i, U_ATT_Z]
        wx, wy, wz = y[10 * n + 3 * i], y[10 * n + 3 * i + 1], y[10 * n + 3 * i + 2]
        # the attachment point's velocity: v + R (w x o), w and o in the body frame
        cx, cy, cz = wy * oz - wz * oy, wz * ox - wx * oz, wx * oy - wy * ox
        for a in range(3):
            pts[0, a] = y[3 * i + a] + r[a, 0] * ox + r[a, 1] * oy + r[a, 2] * oz
            vels[0, a] = y[3 * n + 3 * i + a] + r[a, 0] * cx + r[a, 1] * cy + r[a, 2] * cz
            pts[segs, a] = y[pp + a]
            vels[segs, a] = y[pp + 3 + a]
        m_node = U[i, U_NODE_MASS]
        for j in range(1, segs):
            k = base + 3 * (i * m_nodes + j - 1)
            kv = vbase + 3 * (i * m_nodes + j - 1)
            for a in range(3):
                pts[j, a] = y[k + a]
                vels[j, a] = y[kv + a]
        for j in range(segs + 1):
            for a in range(3):
                nf[j, a] = 0.0
        # each node's weight, drag across the line (the wind between the UAV's and the
        # payload's, by the node's place along the line) and the ground's push
        cdd = U[i, U_LINE_CDD]
        for j in range(1, segs):
            f = j / segs
            t0 = pts[j + 1, 0] - pts[j - 1, 0]
            t1 = pts[j + 1, 1] - pts[j - 1, 1]
            t2 = pts[j + 1, 2] - pts[j - 1, 2]
            tl = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
            if tl > 0.0:
                t0, t1, t2 = t0 / tl, t1 / tl, t2 / tl
            vr0 = vels[j, 0] - (wind[i, 0] + f * (wind[n, 0] - wind[i, 0]))
            vr1 = vels[j, 1] - (wind[i, 1] + f * (wind[n, 1] - wind[i, 1]))
            vr2 = vels[j, 2] - (wind[i, 2] + f * (wind[n, 2] - wind[i, 2]))
            along = vr0 * t0 + vr1 * t1 + vr2 * t2
            vn0, vn1, vn2 = vr0 - along * t0, vr1 - along * t1, vr2 - along * t2
            spn = np.sqrt(vn0 * vn0 + vn1 * vn1 + vn2 * vn2)
            kd = -0.5 * rho * cdd * U[i, U_SEGLEN] * segs / m_nodes * spn
            for a in range(3):
                nv[a] = vels[j, a]
            _ground(pts[j, 2], nv, m_node, G, tmp)
            nf[j, 0] += kd * vn0 + tmp[0]
            nf[j, 1] += kd * vn1 + tmp[1]
            nf[j, 2] += kd * vn2 - m_node * g + tmp[2]
        # the segments: a pull along each, never a push
        for sgm in range(segs):
            d0 = pts[sgm + 1, 0] - pts[sgm, 0]
            d1 = pts[sgm + 1, 1] - pts[sgm, 1]
            d2 = pts[sgm + 1, 2] - pts[sgm, 2]
            ln = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            pull = 0.0
            if ln > U[i, U_SEGLEN] and not (sgm == 0 and U[i, U_BROKEN] != 0.0):
                e0, e1, e2 = d0 / ln, d1 / ln, d2 / ln
                rate = (
                    e0 * (vels[sgm + 1, 0] - vels[sgm, 0])
                    + e1 * (vels[sgm + 1, 1] - vels[sgm, 1])
                    + e2 * (vels[sgm + 1, 2] - vels[sgm, 2])
                )
                pull = U[i, U_KSEG] * (ln - U[i, U_SEGLEN]) + U[i, U_CSEG] * rate
                if pull < 0.0:
                    pull = 0.0
                nf[sgm, 0] += pull * e0
                nf[sgm, 1] += pull * e1
                nf[sgm, 2] += pull * e2
                nf[sgm + 1, 0] -= pull * e0
                nf[sgm + 1, 1] -= pull * e1
                nf[sgm + 1, 2] -= pull * e2
            if sgm == 0:
                tension[i] = pull
        for j in range(1, segs):
            k = base + 3 * (i * m_nodes + j - 1)
            kv = vbase + 3 * (i * m_nodes + j - 1)
            for a in range(3):
                dy[k + a] = vels[j, a]
                dy[kv + a] = nf[j, a] / m_node
        # on the UAV: the pull at its attachment point, and its moment o x (R^T F)
        fb0 = r[0, 0] * nf[0, 0] + r[1, 0] * nf[0, 1] + r[2, 0] * nf[0, 2]
        fb1 = r[0, 1] * nf[0, 0] + r[1, 1] * nf[0, 1] + r[2, 1] * nf[0, 2]
        fb2 = r[0, 2] * nf[0, 0] + r[1, 2] * nf[0, 1] + r[2, 2] * nf[0, 2]
        line_tau[i, 0] = oy * fb2 - oz * fb1
        line_tau[i, 1] = oz * fb0 - ox * fb2
        line_tau[i, 2] = ox * fb1 - oy * fb0
        for a in range(3):
            line_f[i, a] = nf[0, a]
            line_f[n, a] += nf[segs, a]


@njit(cache=True)
def derivative(y, n, U, G, c_cmd, wind, f_ext, engaged, dy, tension, accel, contact_n):
    """dy/dt of the whole system. Also fills tension (N,) in N, accel (N+1, 3) of each UAV and
    the payload in m/s², contact_n (N+1,) ground normal forces. Returns nothing."""
    g = G[G_GRAV]
    rho = G[G_RHO]
    mp = G[G_MP]
    pp = 17 * n
    r = np.empty((3, 3))
    force = np.empty((n + 1, 3))
    tmp = np.empty(3)
    v = np.empty(3)
    lined = G[G_SEGMENTS] > 1.0  # lumped-mass lines; else the massless taut/slack ones
    if lined:
        line_f = np.empty((n + 1, 3))
        line_tau = np.empty((n, 3))
        line_forces(y, n, U, G, wind, line_f, line_tau, dy, tension)
    else:
        line_f = force  # not read
        line_tau = force
    for i in range(n):
        m = U[i, U_MASS]
        q0, q1, q2, q3 = _uav_rotation(y, n, i, r)
        wx, wy, wz = y[10 * n + 3 * i], y[10 * n + 3 * i + 1], y[10 * n + 3 * i + 2]
        thrust = 0.0
        tx = 0.0
        ty = 0.0
        tz = 0.0
        for k in range(4):
            c = y[13 * n + 4 * i + k]
            tk = U[i, U_TROTOR] * c * c
            thrust += tk
            tx += ROTOR_Y_SIGN[k] * U[i, U_LPHI] * tk
            ty -= ROTOR_X_SIGN[k] * U[i, U_LTH] * tk
            tz += ROTOR_SPIN[k] * U[i, U_KYAW] * tk
            cc = min(max(c_cmd[i, k], 0.0), 1.0)
            dy[13 * n + 4 * i + k] = (cc - c) / U[i, U_TAU]
        for a in range(3):
            v[a] = y[3 * n + 3 * i + a]
        # air drag on the airframe, relative to the wind
        vr0, vr1, vr2 = v[0] - wind[i, 0], v[1] - wind[i, 1], v[2] - wind[i, 2]
        sp = np.sqrt(vr0 * vr0 + vr1 * vr1 + vr2 * vr2)
        kd = -0.5 * rho * U[i, U_DRAG] * sp
        # rotor drag (blade flapping and induced drag): against the air velocity in the rotor
        # plane, k per unit mass at hover thrust, in proportion to the thrust
        kr = -U[i, U_RDRAG] * thrust / g
        b0, b1, b2 = r[0, 2], r[1, 2], r[2, 2]  # the body's z axis, world
        along = vr0 * b0 + vr1 * b1 + vr2 * b2
        fn = _ground(y[3 * i + 2] - U[i, U_GEAR], v, m, G, tmp)
        contact_n[i] = fn
        force[i, 0] = b0 * thrust + kd * vr0 + kr * (vr0 - along * b0) + f_ext[i, 0] + tmp[0]
        force[i, 1] = b1 * thrust + kd * vr1 + kr * (vr1 - along * b1) + f_ext[i, 1] + tmp[1]
        force[i, 2] = (
            b2 * thrust - m * g + kd * vr2 + kr * (vr2 - along * b2) + f_ext[i, 2] + tmp[2]
        )
        if lined:
            for a in range(3):
                force[i, a] += line_f[i, a]
            tx += line_tau[i, 0]
            ty += line_tau[i, 1]
            tz += line_tau[i, 2]
        if fn > 0.0:
            # Level a landed UAV: torque along e3 x (R^T e3) with rate damping, as the gear would.
            s = min(fn / (m * g), _LEVEL_MAX_WEIGHTS)
            ex, ey = -r[2, 1], r[2, 0]  # e3 x (R^T e3): world up seen from the body
            tx += s * U[i, U_JX] * (_LEVEL_W * _LEVEL_W * ex - 2 * _LEVEL_W * wx)
            ty += s * U[i, U_JY] * (_LEVEL_W * _LEVEL_W * ey - 2 * _LEVEL_W * wy)
            tz += s * U[i, U_JZ] * (-2 * _LEVEL_W * wz)
        # rigid-body rotation: J w' = tau - w x J w
        jx, jy, jz = U[i, U_JX], U[i, U_JY], U[i, U_JZ]
        dy[10 * n + 3 * i] = (tx - (wy * jz * wz - wz * jy * wy)) / jx
        dy[10 * n + 3 * i + 1] = (ty - (wz * jx * wx - wx * jz * wz)) / jy
        dy[10 * n + 3 * i + 2] = (tz - (wx * jy * wy - wy * jx * wx)) / jz
        # q' = 1/2 q (x) [0, w]
        dy[6 * n + 4 * i] = 0.5 * (-q1 * wx - q2 * wy - q3 * wz)
        dy[6 * n + 4 * i + 1] = 0.5 * (q0 * wx + q2 * wz - q3 * wy)
        dy[6 * n + 4 * i + 2] = 0.5 * (q0 * wy - q1 * wz + q3 * wx)
        dy[6 * n + 4 * i + 3] = 0.5 * (q0 * wz + q1 * wy - q2 * wx)
    # payload
    for a in range(3):
        v[a] = y[pp + 3 + a]
    vr0, vr1, vr2 = v[0] - wind[n, 0], v[1] - wind[n, 1], v[2] - wind[n, 2]
    sp = np.sqrt(vr0 * vr0 + vr1 * vr1 + vr2 * vr2)
    kd = -0.5 * rho * G[G_PDRAG] * sp
    fn = _ground(y[pp + 2], v, mp, G, tmp)
    contact_n[n] = fn
    force[n, 0] = kd * vr0 + f_ext[n, 0] + tmp[0]
    force[n, 1] = kd * vr1 + f_ext[n, 1] + tmp[1]
    force[n, 2] = -mp * g + kd * vr2 + f_ext[n, 2] + tmp[2]
    if lined:
        for a in range(3):
            force[n, a] += line_f[n, a]
        _uav_and_payload_motion(y, n, U, force, accel, dy, mp)
        return

    # tethers: Udwadia-Kalaba with Baumgarte on the engaged set, dropping any that would push
    for i in range(n):
        tension[i] = 0.0
    active = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        active[i] = engaged[i]
    # each from its tie point: a tether tied off the centre of mass (U_ATT_*: `_tied`) runs
    # from a point that moves with the body's rotation too (its terms computed on the fly:
    # the centred tether's path allocates nothing more)
    rpi = np.empty((n, 3))
    for i in range(n):
        rpi[i, 0], rpi[i, 1], rpi[i, 2] = _tether_vector(y, n, U, G, i)
    # the engaged tethers' complementarity problem over K (A M^-1 A^T, scaled) and rhs
    lam = np.zeros(n)
    idx = np.flatnonzero(active)
    ne = idx.shape[0]
    if ne > 0:
        K = np.empty((ne, ne))
        rhs = np.empty(ne)
        for ai in range(ne):
            i = idx[ai]
            inv_mi = 0.0 if U[i, U_FIXED] != 0.0 else 1.0 / U[i, U_MASS]
            c_err = 0.0
            cdot = 0.0
            vv = 0.0
            aa = 0.0
            tied = _tied(U, G, i) and U[i, U_FIXED] == 0.0
            tv = (0.0, 0.0, 0.0)
            ta = (0.0, 0.0, 0.0)
            if tied:
                tv, ta = _tie_motion(y, n, U, i, dy)
            for a in range(3):
                vpi = y[3 * n + 3 * i + a] - y[pp + 3 + a]
                if tied:
                    vpi += tv[a]
                c_err += rpi[i, a] * rpi[i, a]
                cdot += 2.0 * rpi[i, a] * vpi
                vv += vpi * vpi
                acc_i = 0.0 if U[i, U_FIXED] != 0.0 else force[i, a] * inv_mi
                if tied:
                    acc_i += ta[a]
                aa += 2.0 * rpi[i, a] * (acc_i - force[n, a] / mp)
            c_err -= U[i, U_LEN] * U[i, U_LEN]
            b = -2.0 * vv
            if G[G_BAUMGARTE] != 0.0:
                b -= 2.0 * G[G_ALPHA] * cdot + G[G_BETA] * G[G_BETA] * c_err
            rhs[ai] = b - aa
            for bj in range(ne):
                j = idx[bj]
                dot = rpi[i, 0] * rpi[j, 0] + rpi[i, 1] * rpi[j, 1] + rpi[i, 2] * rpi[j, 2]
                K[ai, bj] = 4.0 * dot / mp
                if i == j:
                    K[ai, bj] += 4.0 * dot * inv_mi
                    if tied:  # the pull's moment turns the body: (o x Rᵀd)ᵀ J⁻¹ (o x Rᵀd)
                        K[ai, bj] += 4.0 * _turn_term(y, n, U, i, rpi[i, 0], rpi[i, 1], rpi[i, 2])
        # K lambda = rhs holds for the taut ones; with mu = -lambda (a pull) that is the LCP
        # mu >= 0, w = K mu + rhs >= 0, mu w = 0 (w > 0: the free motion would shorten it)
        taut = np.ones(ne, dtype=np.bool_)
        mu = solve_unilateral(K, rhs, taut)
        for ai in range(ne):
            active[idx[ai]] = taut[ai]
            lam[idx[ai]] = -mu[ai]
    for i in range(n):
        if active[i]:
            ln = np.sqrt(rpi[i, 0] ** 2 + rpi[i, 1] ** 2 + rpi[i, 2] ** 2)
            tension[i] = -2.0 * lam[i] * ln
            for a in range(3):
                fc = 2.0 * lam[i] * rpi[i, a]
                force[i, a] += fc
                force[n, a] -= fc
            if _tied(U, G, i):  # its moment about the centre of mass, o x (Rᵀ f)
                _turn(
                    y,
                    n,
                    U,
                    i,
                    2.0 * lam[i] * rpi[i, 0],
                    2.0 * lam[i] * rpi[i, 1],
                    2.0 * lam[i] * rpi[i, 2],
                    dy,
                    10 * n + 3 * i,
                )
    _uav_and_payload_motion(y, n, U, force, accel, dy, mp)


@njit(cache=True, inline="always")
def _qrot(q0, q1, q2, q3, x, y, z):
    """(x, y, z) turned by the unit quaternion [q0, q1, q2, q3] (body -> world; its
    conjugate, world -> body): v + q0 t + q_v x t, t = 2 q_v x v."""
    tx, ty, tz = 2.0 * (q2 * z - q3 * y), 2.0 * (q3 * x - q1 * z), 2.0 * (q1 * y - q2 * x)
    return (
        x + q0 * tx + (q2 * tz - q3 * ty),
        y + q0 * ty + (q3 * tx - q1 * tz),
        z + q0 * tz + (q1 * ty - q2 * tx),
    )


@njit(cache=True, inline="always")
def _quat(y, n, i):
    k = 6 * n + 4 * i
    return y[k], y[k + 1], y[k + 2], y[k + 3]


@njit(cache=True, inline="always")
def _tether_vector(y, n, U, G, i):
    """From the payload to UAV i's tie point (its centre of mass, or the offset tie), world."""
    pp = 17 * n
    d0, d1, d2 = y[3 * i] - y[pp], y[3 * i + 1] - y[pp + 1], y[3 * i + 2] - y[pp + 2]
    if _tied(U, G, i):
        ox, oy, oz = _tie_offset(y, n, U, i)
        d0, d1, d2 = d0 + ox, d1 + oy, d2 + oz
    return d0, d1, d2


@njit(cache=True, inline="always")
def _tied(U, G, i):
    """UAV i's tether is tied off its centre of mass (G_TIED first: one test for a scenario
    whose tethers are all tied at the centre, the paper's)."""
    if G[G_TIED] == 0.0:
        return False
    return not (U[i, U_ATT_X] == 0.0 and U[i, U_ATT_Y] == 0.0 and U[i, U_ATT_Z] == 0.0)


@njit(cache=True, inline="always")
def _tie_offset(y, n, U, i):
    """R o: the tie point from UAV i's centre of mass, world."""
    q0, q1, q2, q3 = _quat(y, n, i)
    return _qrot(q0, q1, q2, q3, U[i, U_ATT_X], U[i, U_ATT_Y], U[i, U_ATT_Z])


@njit(cache=True, inline="always")
def _tie_motion(y, n, U, i, dy):
    """The tie point's velocity less the body's, R (w x o), and the part of its acceleration
    that is not the body's translation, R (w' x o) + R (w x (w x o)), w' the rotation's
    acceleration in dy (without the tether's moment), world."""
    ox, oy, oz = U[i, U_ATT_X], U[i, U_ATT_Y], U[i, U_ATT_Z]
    wx, wy, wz = y[10 * n + 3 * i], y[10 * n + 3 * i + 1], y[10 * n + 3 * i + 2]
    ax, ay, az = dy[10 * n + 3 * i], dy[10 * n + 3 * i + 1], dy[10 * n + 3 * i + 2]
    cx, cy, cz = wy * oz - wz * oy, wz * ox - wx * oz, wx * oy - wy * ox  # w x o
    ex = (ay * oz - az * oy) + (wy * cz - wz * cy)  # w' x o + w x (w x o)
    ey = (az * ox - ax * oz) + (wz * cx - wx * cz)
    ez = (ax * oy - ay * ox) + (wx * cy - wy * cx)
    q0, q1, q2, q3 = _quat(y, n, i)
    return _qrot(q0, q1, q2, q3, cx, cy, cz), _qrot(q0, q1, q2, q3, ex, ey, ez)


@njit(cache=True, inline="always")
def _turn_term(y, n, U, i, d0, d1, d2):
    """(o x Rᵀd)ᵀ J⁻¹ (o x Rᵀd): how much a pull along d at the tie point o turns UAV i."""
    q0, q1, q2, q3 = _quat(y, n, i)
    db0, db1, db2 = _qrot(q0, -q1, -q2, -q3, d0, d1, d2)
    ox, oy, oz = U[i, U_ATT_X], U[i, U_ATT_Y], U[i, U_ATT_Z]
    m0, m1, m2 = oy * db2 - oz * db1, oz * db0 - ox * db2, ox * db1 - oy * db0
    return m0 * m0 / U[i, U_JX] + m1 * m1 / U[i, U_JY] + m2 * m2 / U[i, U_JZ]


@njit(cache=True, inline="always")
def _turn(y, n, U, i, f0, f1, f2, target, k):
    """Add J⁻¹ (o x Rᵀf), the turn a force f (world) at UAV i's tie point gives it, to
    target[k : k + 3] (an angular acceleration, or with an impulse the rates)."""
    q0, q1, q2, q3 = _quat(y, n, i)
    fb0, fb1, fb2 = _qrot(q0, -q1, -q2, -q3, f0, f1, f2)
    ox, oy, oz = U[i, U_ATT_X], U[i, U_ATT_Y], U[i, U_ATT_Z]
    target[k] += (oy * fb2 - oz * fb1) / U[i, U_JX]
    target[k + 1] += (oz * fb0 - ox * fb2) / U[i, U_JY]
    target[k + 2] += (ox * fb1 - oy * fb0) / U[i, U_JZ]


@njit(cache=True, inline="always")
def _uav_and_payload_motion(y, n, U, force, accel, dy, mp):
    """The bodies' translation from their total forces (a fixed UAV stays put)."""
    pp = 17 * n
    for i in range(n):
        fixed = U[i, U_FIXED] != 0.0
        for a in range(3):
            acc = 0.0 if fixed else force[i, a] / U[i, U_MASS]
            accel[i, a] = acc
            dy[3 * i + a] = y[3 * n + 3 * i + a]
            dy[3 * n + 3 * i + a] = acc
        if fixed:
            for a in range(3):
                dy[3 * i + a] = 0.0
                dy[10 * n + 3 * i + a] = 0.0
            for a in range(4):
                dy[6 * n + 4 * i + a] = 0.0
    for a in range(3):
        accel[n, a] = force[n, a] / mp
        dy[pp + a] = y[pp + 3 + a]
        dy[pp + 3 + a] = force[n, a] / mp


@njit(cache=True)
def _normalise_quats(y, n):
    for i in range(n):
        o = 6 * n + 4 * i
        nn = np.sqrt(y[o] ** 2 + y[o + 1] ** 2 + y[o + 2] ** 2 + y[o + 3] ** 2)
        for a in range(4):
            y[o + a] /= nn


class StepWork:
    """A step's temporaries, made once per Physics (a step made them anew: about a tenth of
    its time): RK4's stages and the state between them (rows of `stages`), and the outputs
    of the derivatives whose outputs nobody reads."""

    def __init__(self, n: int, state_size: int):
        self.stages = np.empty((5, state_size))  # k1, k2, k3, k4, the stage's state
        self.tension = np.empty(n)
        self.accel = np.empty((n + 1, 3))
        self.contact = np.empty(n + 1)

    def args(self) -> tuple:
        return self.stages, self.tension, self.accel, self.contact


@njit(cache=True)
def step_rk4(
    y, dt, n, U, G, c_cmd, wind, f_ext, engaged, tension, accel, contact_n, stages, t_s, a_s, c_s
):
    """Advance y by dt (classic RK4). Outputs are those of the state at the step's start.
    `stages` (5, len(y)), t_s, a_s, c_s: StepWork's temporaries. Each stage's state and the
    sum are the array expressions' operations in their order (y + (dt / 2) k1; y + dt / 6
    (((k1 + 2 k2) + 2 k3) + k4)), element by element."""
    k1, k2, k3, k4, ys = stages[0], stages[1], stages[2], stages[3], stages[4]
    m = y.shape[0]
    derivative(y, n, U, G, c_cmd, wind, f_ext, engaged, k1, tension, accel, contact_n)
    h = 0.5 * dt
    for j in range(m):
        ys[j] = y[j] + h * k1[j]
    derivative(ys, n, U, G, c_cmd, wind, f_ext, engaged, k2, t_s, a_s, c_s)
    for j in range(m):
        ys[j] = y[j] + h * k2[j]
    derivative(ys, n, U, G, c_cmd, wind, f_ext, engaged, k3, t_s, a_s, c_s)
    for j in range(m):
        ys[j] = y[j] + dt * k3[j]
    derivative(ys, n, U, G, c_cmd, wind, f_ext, engaged, k4, t_s, a_s, c_s)
    h6 = dt / 6.0
    for j in range(m):
        y[j] += h6 * (((k1[j] + 2.0 * k2[j]) + 2.0 * k3[j]) + k4[j])
    _normalise_quats(y, n)


@njit(cache=True)
def step_euler(
    y, dt, n, U, G, c_cmd, wind, f_ext, engaged, tension, accel, contact_n, stages, t_s, a_s, c_s
):
    """Advance y by dt, semi-implicit Euler: velocities first, positions with the new ones."""
    k1 = stages[0]
    derivative(y, n, U, G, c_cmd, wind, f_ext, engaged, k1, tension, accel, contact_n)
    # velocity-like parts: vel, omega, rotor, payload vel, the lines' nodes' velocities
    nodes = (y.shape[0] - (17 * n + 6)) // 2
    y[3 * n : 6 * n] += dt * k1[3 * n : 6 * n]
    y[10 * n : 17 * n] += dt * k1[10 * n : 17 * n]
    y[17 * n + 3 : 17 * n + 6] += dt * k1[17 * n + 3 : 17 * n + 6]
    y[17 * n + 6 + nodes :] += dt * k1[17 * n + 6 + nodes :]
    derivative(
        y,
        n,
        U,
        G,
        c_cmd,
        wind,
        f_ext,
        engaged,
        k1,
        t_s,
        a_s,
        c_s,
    )
    y[0 : 3 * n] += dt * k1[0 : 3 * n]
    y[6 * n : 10 * n] += dt * k1[6 * n : 10 * n]
    y[17 * n : 17 * n + 3] += dt * k1[17 * n : 17 * n + 3]
    y[17 * n + 6 : 17 * n + 6 + nodes] += dt * k1[17 * n + 6 : 17 * n + 6 + nodes]
    _normalise_quats(y, n)


@njit(cache=True)
def _one_step(rk4, y, dt, n, U, G, c_cmd, wind, f_ext, engaged, tension, accel, contact_n, *work):
    if rk4:
        step_rk4(y, dt, n, U, G, c_cmd, wind, f_ext, engaged, tension, accel, contact_n, *work)
    else:
        step_euler(y, dt, n, U, G, c_cmd, wind, f_ext, engaged, tension, accel, contact_n, *work)


@njit(cache=True)
def step_and_engage(
    rk4,
    y,
    dt,
    n,
    U,
    G,
    c_cmd,
    wind,
    f_ext,
    engaged,
    tension,
    accel,
    contact_n,
    dropped,
    engaged_now,
    in_contact,
    flipped,
    impulse,
    stages,
    t_s,
    a_s,
    c_s,
):
    """One step (RK4 if rk4, else semi-implicit Euler), then the tethers' discrete modes: one
    compiled call per physics step. Returns how
    many things changed: tethers that went slack or taut, and bodies whose ground contact
    (`in_contact`, 1/0, -1 not known yet; its changes flagged in `flipped`) began or ended,
    so that the caller looks at the flags only when there is something to see."""
    if G[G_SEGMENTS] > 1.0:
        # lumped-mass lines: their stiff segments need sub-steps (G_SUBSTEPS, set from
        # their highest frequency, physics.py); the outputs are the first's. No discrete
        # modes: a line's slack is its segments' own
        sub = int(G[G_SUBSTEPS])
        h = dt / sub
        work = (stages, t_s, a_s, c_s)
        for k in range(sub):
            if k == 0:
                _one_step(
                    rk4, y, h, n, U, G, c_cmd, wind, f_ext, engaged, tension, accel, contact_n,
                    *work,
                )  # fmt: skip
            else:
                _one_step(rk4, y, h, n, U, G, c_cmd, wind, f_ext, engaged, t_s, a_s, c_s, *work)
        for i in range(n):
            dropped[i] = False
            engaged_now[i] = False
            impulse[i] = 0.0
    else:
        _one_step(
            rk4, y, dt, n, U, G, c_cmd, wind, f_ext, engaged, tension, accel, contact_n, stages,
            t_s, a_s, c_s,
        )  # fmt: skip
        engage_tethers(y, n, U, G, engaged, tension, dropped, engaged_now, impulse)
    changes = 0
    for i in range(n):
        if dropped[i] or engaged_now[i]:
            changes += 1
    for i in range(n + 1):
        now = 1 if contact_n[i] > 0 else 0
        flipped[i] = in_contact[i] >= 0 and now != in_contact[i]
        if flipped[i]:
            changes += 1
        in_contact[i] = now
    return changes


@njit(cache=True)
def steps_and_engage(k_steps, evaluate_end, end_out, *step_args):
    """Up to k_steps steps with the inputs held (`step_and_engage(*step_args)` each), ending
    early after a step in which something changed, so that its flags are seen at that step:
    one compiled call for the steps between the world's outputs (a sensor sample, a truth
    row). Returns (steps done, changes of the last step). `evaluate_end`: once all k_steps
    are done, `derivative` at the state they end in, with the same inputs, into `end_out`
    (dy, tension, accel, contact): what an IMU sampled there reads, in the same call."""
    done, changes = k_steps, 0
    for k in range(k_steps):
        changes = step_and_engage(*step_args)
        if changes:
            done = k + 1
            break
    if evaluate_end and done == k_steps:
        derivative(
            step_args[1], step_args[3], step_args[4], step_args[5], step_args[6],
            step_args[7], step_args[8], step_args[9], end_out[0], end_out[1], end_out[2],
            end_out[3],
        )  # fmt: skip
    return done, changes


@njit(cache=True)
def engage_tethers(y, n, U, G, engaged, tension_prev, dropped_out, engaged_out, impulse_out):
    """Discrete tether modes after a step. An engaged tether that carried no tension (it was
    dropped because it would push) goes slack; a slack one at full length engages, and every
    engaged tether that is separating gets an inelastic impulse (post-impact relative speed
    along it 0), solved jointly because they share the payload. Fills flags of what changed
    and each tether's impulse (N s, the snatch load; 0 where none)."""
    mp = G[G_MP]
    pp = 17 * n
    for i in range(n):
        dropped_out[i] = False
        engaged_out[i] = False
        impulse_out[i] = 0.0
        d0, d1, d2 = _tether_vector(y, n, U, G, i)
        ln = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if engaged[i] and tension_prev[i] <= 0.0 and ln < U[i, U_LEN]:
            engaged[i] = False
            dropped_out[i] = True
        elif not engaged[i] and ln >= U[i, U_LEN]:
            engaged[i] = True
            engaged_out[i] = True
    if not engaged_out.any():
        return
    q = np.zeros((n, 3))
    u = np.zeros(n)
    for i in range(n):
        if engaged[i]:
            q[i, 0], q[i, 1], q[i, 2] = _tether_vector(y, n, U, G, i)
            ln = 0.0
            for a in range(3):
                ln += q[i, a] ** 2
            ln = np.sqrt(ln)
            tv = (0.0, 0.0, 0.0)
            if _tied(U, G, i) and U[i, U_FIXED] == 0.0:
                wx, wy, wz = y[10 * n + 3 * i], y[10 * n + 3 * i + 1], y[10 * n + 3 * i + 2]
                ox, oy, oz = U[i, U_ATT_X], U[i, U_ATT_Y], U[i, U_ATT_Z]
                q0, q1, q2, q3 = _quat(y, n, i)
                tv = _qrot(q0, q1, q2, q3, wy * oz - wz * oy, wz * ox - wx * oz, wx * oy - wy * ox)
            for a in range(3):
                q[i, a] /= ln
                u[i] += q[i, a] * (y[3 * n + 3 * i + a] - y[pp + 3 + a] + tv[a])
    use = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        use[i] = engaged[i] and u[i] > 0.0 or (engaged[i] and not engaged_out[i])
    for _ in range(n + 1):
        idx = np.flatnonzero(use)
        ne = idx.shape[0]
        if ne == 0:
            return
        K = np.empty((ne, ne))
        rhs = np.empty(ne)
        for ai in range(ne):
            i = idx[ai]
            rhs[ai] = u[i]
            for bj in range(ne):
                j = idx[bj]
                K[ai, bj] = (q[i, 0] * q[j, 0] + q[i, 1] * q[j, 1] + q[i, 2] * q[j, 2]) / mp
            if U[i, U_FIXED] == 0.0:
                K[ai, ai] += 1.0 / U[i, U_MASS]
                if _tied(U, G, i):
                    K[ai, ai] += _turn_term(y, n, U, i, q[i, 0], q[i, 1], q[i, 2])
        solve_in_place(K, rhs)
        p = rhs
        worst = -1
        for ai in range(ne):
            if p[ai] < -1e-12 and (worst < 0 or p[ai] < p[worst]):
                worst = ai
        if worst < 0:
            for ai in range(ne):
                i = idx[ai]
                impulse_out[i] = p[ai]
                for a in range(3):
                    if U[i, U_FIXED] == 0.0:
                        y[3 * n + 3 * i + a] -= p[ai] * q[i, a] / U[i, U_MASS]
                    y[pp + 3 + a] += p[ai] * q[i, a] / mp
                if _tied(U, G, i) and U[i, U_FIXED] == 0.0:  # the impulse at the tie point turns it
                    _turn(
                        y,
                        n,
                        U,
                        i,
                        -p[ai] * q[i, 0],
                        -p[ai] * q[i, 1],
                        -p[ai] * q[i, 2],
                        y,
                        10 * n + 3 * i,
                    )
            return
        use[idx[worst]] = False


def mixer(l_phi_m: float, l_theta_m: float, k_yaw_m: float) -> np.ndarray:
    """B with [F, tau_x, tau_y, tau_z] = B @ rotor thrusts (FLU body), ArduPilot quad-X order."""
    return np.array(
        [
            np.ones(4),
            ROTOR_Y_SIGN * l_phi_m,
            -ROTOR_X_SIGN * l_theta_m,
            ROTOR_SPIN * k_yaw_m,
        ]
    )


@njit(cache=True)
def mix_into(wrench, rows, count, mix_inv, rotor_thrust_max_n, rotor_cmd):
    """Rows rows[:count] of `rotor_cmd` (N, 4) from their UAVs' [F, tau_x, tau_y, tau_z]
    (wrench[k] for UAV row rows[k]; F below 0 is 0).

    Rotor thrusts are clipped to [0, max]: a demand beyond what the rotors give saturates, as
    it would on the vehicle (no priority between thrust and torque). Compiled, in place: the
    world mixes every commanded UAV every control frame."""
    for k in range(count):
        i = rows[k]
        thrust = max(wrench[k, 0], 0.0)
        for r in range(4):
            f = mix_inv[i, r, 0] * thrust
            for a in range(3):
                f += mix_inv[i, r, a + 1] * wrench[k, a + 1]
            rotor_cmd[i, r] = math.sqrt(min(max(f / rotor_thrust_max_n[i], 0.0), 1.0))


@njit(cache=True)
def all_finite(a):
    """Whether every element of the 1-D array `a` is finite (the world checks its state
    every frame: a numpy reduction costs more than the loop)."""
    for k in range(a.shape[0]):
        if not math.isfinite(a[k]):
            return False
    return True


@njit(cache=True)
def any_at_least(a, limit):
    """Whether any element of the 2-D array `a` is `limit` or more."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if a[i, j] >= limit:
                return True
    return False


@dataclass
class StepOutputs:
    """What one step reports about the state at its start."""

    tension_n: np.ndarray  # (N,)
    accel_m_s2: np.ndarray  # (N+1, 3): UAVs then payload, world frame
    contact_n: np.ndarray  # (N+1,) ground normal force
    slackened: np.ndarray  # (N,) bool: went slack at the end of this step
    tautened: np.ndarray  # (N,) bool: re-engaged (with an impulse) at the end of this step
    contact_flipped: np.ndarray  # (N+1,) bool: ground contact began or ended since the last step
    impulse_n_s: np.ndarray  # (N,) each tether's engagement impulse at the step's end (0: none)
    changes: int = 0  # how many of the flags above are set
