"""Physics, the physical system of a scenario: parameters, initial state, and a stepper around
the kernels of kernels.py. Still no I/O: the world process drives it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.frames import quat_from_euler, quat_to_rot, rot_to_quat
from ..model.tension import GRAVITY_M_S2
from ..scenario import Config, initial_directions
from . import kernels as ph


@dataclass
class SystemParams:
    n: int
    dt_s: float
    U: np.ndarray  # (N, NU) per-UAV parameters, columns physics.U_*
    G: np.ndarray  # (NG,) global parameters, physics.G_*
    integrator: str = "rk4"
    mix_inv: np.ndarray = field(default=None)  # (N, 4, 4) wrench -> rotor thrusts

    @property
    def rotor_thrust_max_n(self) -> np.ndarray:
        return self.U[:, ph.U_TROTOR]

    @property
    def uav_mass_kg(self) -> np.ndarray:
        return self.U[:, ph.U_MASS]

    @property
    def payload_mass_kg(self) -> float:
        return float(self.G[ph.G_MP])

    @property
    def tether_length_m(self) -> np.ndarray:
        return self.U[:, ph.U_LEN]

    @property
    def segments(self) -> int:
        """Segments of each tether: 1, the massless taut/slack line; more, a lumped-mass one."""
        return int(self.G[ph.G_SEGMENTS])

    @property
    def attachment_m(self) -> np.ndarray:
        """Where each tether is attached, body FLU from the UAV's centre of mass, (N, 3)."""
        return self.U[:, ph.U_ATT_X : ph.U_ATT_Z + 1]


def make_params(
    n: int,
    uav_mass_kg,
    thrust_max_n,
    inertia_kg_m2,
    arm_length_m,
    tether_length_m,
    payload_mass_kg: float,
    *,
    dt_s: float = 1e-3,
    rotor_time_constant_s=0.02,
    rotor_yaw_torque_m=0.016,
    uav_drag_area_m2=0.0,
    rotor_drag_per_s=0.0,
    landing_gear_height_m=0.1,
    payload_drag_area_m2=0.0,
    air_density_kg_m3=1.225,
    ground: bool = True,
    ground_height_m=0.0,
    ground_frequency_hz=30.0,
    ground_damping_ratio=0.9,
    ground_friction=0.6,
    baumgarte: bool = True,
    baumgarte_alpha=20.0,
    baumgarte_beta=20.0,
    fixed=None,
    integrator: str = "rk4",
    tether_segments: int = 1,
    tether_mass_per_length_kg_m=0.0,
    tether_stiffness_n_m=10_000.0,
    tether_damping_ratio=0.1,
    tether_diameter_m=0.0,
    tether_drag_coefficient=1.2,
    tether_attachment_m=(0.0, 0.0, 0.0),
) -> SystemParams:
    """Parameters from plain numbers (scalars broadcast over the N UAVs). Tethers of one
    segment are massless taut/slack lines of fixed length; of K > 1 segments, lumped-mass
    lines (kernels.line_forces) whose K - 1 interior nodes share the line's mass and drag,
    the stiffness being the whole line's EA / L."""
    U = np.zeros((n, ph.NU))
    b = lambda v: np.broadcast_to(np.asarray(v, float), (n,))  # noqa: E731
    inertia = np.broadcast_to(np.asarray(inertia_kg_m2, float), (n, 3))
    arms = np.broadcast_to(np.asarray(arm_length_m, float), (n, 2))
    U[:, ph.U_MASS] = b(uav_mass_kg)
    U[:, ph.U_JX : ph.U_JZ + 1] = inertia
    U[:, ph.U_TROTOR] = b(thrust_max_n) / 4.0
    U[:, ph.U_TAU] = b(rotor_time_constant_s)
    U[:, ph.U_KYAW] = b(rotor_yaw_torque_m)
    U[:, ph.U_DRAG] = b(uav_drag_area_m2)
    U[:, ph.U_RDRAG] = b(rotor_drag_per_s)
    U[:, ph.U_GEAR] = b(landing_gear_height_m)
    U[:, ph.U_LEN] = b(tether_length_m)
    U[:, ph.U_LPHI] = arms[:, 0]
    U[:, ph.U_LTH] = arms[:, 1]
    U[:, ph.U_FIXED] = 0.0 if fixed is None else b(fixed)
    segments = int(tether_segments)
    sub = 1
    if segments > 1:
        length = b(tether_length_m)
        m_node = b(tether_mass_per_length_kg_m) * length / (segments - 1)
        k_seg = b(tether_stiffness_n_m) * segments  # K springs in series make EA / L
        U[:, ph.U_NODE_MASS] = m_node
        U[:, ph.U_KSEG] = k_seg
        U[:, ph.U_CSEG] = 2.0 * b(tether_damping_ratio) * np.sqrt(k_seg * m_node)
        U[:, ph.U_SEGLEN] = length / segments
        U[:, ph.U_LINE_CDD] = b(tether_drag_coefficient) * b(tether_diameter_m)
        # a chain's highest axial mode, 2 sqrt(k / m), m the lightest point on it (a node,
        # or a payload lighter than one): RK4 is stable to about 2.8 rad a step on it;
        # sub-steps keep each at most 2
        lightest = np.minimum(m_node, payload_mass_kg)
        omega_max = float(np.max(2.0 * np.sqrt(k_seg / lightest)))
        sub = max(1, int(np.ceil(dt_s * omega_max / 2.0)))
    U[:, ph.U_ATT_X : ph.U_ATT_Z + 1] = np.broadcast_to(
        np.asarray(tether_attachment_m, float), (n, 3)
    )
    G = np.zeros(ph.NG)
    G[ph.G_MP] = payload_mass_kg
    G[ph.G_PDRAG] = payload_drag_area_m2
    G[ph.G_RHO] = air_density_kg_m3
    G[ph.G_GRAV] = GRAVITY_M_S2
    G[ph.G_GROUND_ON] = 1.0 if ground else 0.0
    G[ph.G_GROUND_Z] = ground_height_m
    G[ph.G_GROUND_W] = 2 * np.pi * ground_frequency_hz
    G[ph.G_GROUND_ZETA] = ground_damping_ratio
    G[ph.G_MU] = ground_friction
    G[ph.G_ALPHA] = baumgarte_alpha
    G[ph.G_BETA] = baumgarte_beta
    G[ph.G_BAUMGARTE] = 1.0 if baumgarte else 0.0
    G[ph.G_SEGMENTS] = segments
    G[ph.G_SUBSTEPS] = sub
    G[ph.G_TIED] = 1.0 if np.any(U[:, ph.U_ATT_X : ph.U_ATT_Z + 1] != 0.0) else 0.0
    mix_inv = np.stack(
        [
            np.linalg.inv(ph.mixer(U[i, ph.U_LPHI], U[i, ph.U_LTH], U[i, ph.U_KYAW]))
            for i in range(n)
        ]
    )
    return SystemParams(n, dt_s, U, G, integrator, mix_inv)


# Without a payload the physics keeps a placeholder body resting on the ground, tied to no
# UAV (its tethers are too long ever to tighten): one code path for both kinds of scenario.
NO_PAYLOAD_MASS_KG = 1.0
NO_TETHER_LENGTH_M = 1e9


def params_from_config(cfg: Config) -> SystemParams:
    sc, w, u = cfg.scenario, cfg.scenario.world, cfg.uav
    return make_params(
        cfg.n_uavs,
        u.mass_kg,
        u.thrust_max_n,
        u.inertia_kg_m2,
        u.arm_length_m,
        sc.tethers.length_m if cfg.payload else NO_TETHER_LENGTH_M,
        cfg.payload.mass_kg if cfg.payload else NO_PAYLOAD_MASS_KG,
        dt_s=1.0 / w.physics_rate_hz,
        rotor_time_constant_s=u.rotor_time_constant_s,
        rotor_yaw_torque_m=u.rotor_yaw_torque_m,
        uav_drag_area_m2=u.drag_area_m2,
        rotor_drag_per_s=u.rotor_drag_per_s,
        landing_gear_height_m=u.landing_gear_height_m,
        payload_drag_area_m2=cfg.payload.drag_area_m2 if cfg.payload else 0.0,
        air_density_kg_m3=w.air_density_kg_m3,
        ground=w.ground.enabled,
        ground_height_m=w.ground.height_m,
        ground_frequency_hz=w.ground.contact_frequency_hz,
        ground_damping_ratio=w.ground.damping_ratio,
        ground_friction=w.ground.friction,
        baumgarte=w.baumgarte,
        baumgarte_alpha=w.baumgarte_alpha_per_s,
        baumgarte_beta=w.baumgarte_beta_per_s,
        integrator=w.integrator,
        **_line_params(sc.tethers if cfg.payload else None),
    )


def _line_params(t) -> dict:
    """[tethers]' line model (a scenario without a payload has no lines)."""
    if t is None:
        return {}
    return {
        "tether_segments": t.segments,
        "tether_mass_per_length_kg_m": t.mass_per_length_kg_m,
        "tether_stiffness_n_m": t.stiffness_n_m,
        "tether_damping_ratio": t.axial_damping_ratio,
        "tether_diameter_m": t.diameter_m,
        "tether_drag_coefficient": t.drag_coefficient,
        "tether_attachment_m": t.attachment_m,
    }


class State:
    """The continuous state y (physics.layout) and the tethers' discrete modes. The named
    attributes are views into y."""

    def __init__(self, y: np.ndarray, engaged: np.ndarray, n: int, segments: int = 1):
        self.y, self.engaged, self.n, self.segments = y, engaged, n, segments
        lay = ph.layout(n, segments)
        self.uav_pos_m = y[lay["pos"]].reshape(n, 3)
        self.uav_vel_m_s = y[lay["vel"]].reshape(n, 3)
        self.uav_quat = y[lay["quat"]].reshape(n, 4)
        self.uav_omega_rad_s = y[lay["omega"]].reshape(n, 3)  # body FLU
        self.rotor_speed = y[lay["rotor"]].reshape(n, 4)  # normalised, 0..1
        self.payload_pos_m = y[lay["payload_pos"]]
        self.payload_vel_m_s = y[lay["payload_vel"]]
        # lumped-mass lines: their interior nodes, (N, segments - 1, 3), UAV to payload
        self.node_pos_m = y[lay["node_pos"]].reshape(n, segments - 1, 3)
        self.node_vel_m_s = y[lay["node_vel"]].reshape(n, segments - 1, 3)

    def copy(self) -> State:
        return State(self.y.copy(), self.engaged.copy(), self.n, self.segments)


def make_state(
    p: SystemParams,
    uav_pos_m,
    payload_pos_m,
    uav_vel_m_s=None,
    payload_vel_m_s=None,
    uav_quat=None,
    engaged=None,
    hover_payload: bool = True,
) -> State:
    """A state; rotors spinning at what holds each UAV (and, if hover_payload and its tether
    is engaged, its share of the payload) in a static hover, level."""
    n = p.n
    k = p.segments
    s = State(np.zeros(ph.state_size(n, k)), np.zeros(n, dtype=bool), n, k)
    s.uav_pos_m[:] = uav_pos_m
    s.payload_pos_m[:] = payload_pos_m
    if uav_vel_m_s is not None:
        s.uav_vel_m_s[:] = uav_vel_m_s
    if payload_vel_m_s is not None:
        s.payload_vel_m_s[:] = payload_vel_m_s
    s.uav_quat[:] = [1.0, 0.0, 0.0, 0.0] if uav_quat is None else uav_quat
    # each tether from its tie point (the centre of mass, or the attitude's offset tie)
    tether = tie_points(p, s) - s.payload_pos_m
    d = np.linalg.norm(tether, axis=1)
    s.engaged[:] = d >= p.tether_length_m - 1e-9 if engaged is None else engaged
    if hover_payload:
        # Static hover: each UAV's thrust vector cancels its weight and its tether's pull,
        # f_i R_i e3 = m_i g e3 + T_i q_i, so the attitude tilts b3 along it.
        q = tether / np.maximum(d, 1e-12)[:, None]
        tens = static_tensions(q, s.engaged, p.payload_mass_kg)
        f_vec = (p.uav_mass_kg * GRAVITY_M_S2)[:, None] * np.array([0, 0, 1.0]) + tens[:, None] * q
        thrust = np.linalg.norm(f_vec, axis=1)
        for i in range(n):
            yaw = np.arctan2(*_yaw_sin_cos(s.uav_quat[i]))
            s.uav_quat[i] = rot_to_quat(attitude_from_thrust_dir(f_vec[i] / thrust[i], yaw))
        s.rotor_speed[:] = np.sqrt(np.clip(thrust / 4 / p.rotor_thrust_max_n, 0, 1))[:, None]
    if k > 1:
        place_line_nodes(p, s)
    return s


def tie_points(p: SystemParams, s: State) -> np.ndarray:
    """Where each tether is tied, world (N, 3): the UAV's centre of mass moved by its
    attitude's turn of `attachment_m`."""
    if not np.any(p.attachment_m):
        return s.uav_pos_m.copy()
    return s.uav_pos_m + np.einsum("nij,nj->ni", _rotations(s.uav_quat), p.attachment_m)


def _rotations(quats) -> np.ndarray:
    return np.stack([quat_to_rot(q) for q in quats])


def place_line_nodes(p: SystemParams, s: State) -> None:
    """Lumped-mass lines' nodes evenly on the straight line from each attachment point to
    the payload, at rest (a taut line starts at its rest length: its weight and the
    payload's stretch it in the first milliseconds)."""
    k = p.segments
    frac = np.arange(1, k)[:, None] / k
    for i, start in enumerate(tie_points(p, s)):
        s.node_pos_m[i] = start + frac * (s.payload_pos_m - start)
        s.node_vel_m_s[i] = s.uav_vel_m_s[i] + frac * (s.payload_vel_m_s - s.uav_vel_m_s[i])


def _yaw_sin_cos(quat):
    w, x, y, z = quat
    return 2 * (w * z + x * y), 1 - 2 * (y * y + z * z)


def attitude_from_thrust_dir(b3: np.ndarray, yaw_rad: float) -> np.ndarray:
    """The rotation with body z along b3 and heading yaw (body x in the plane of yaw)."""
    b1c = np.array([np.cos(yaw_rad), np.sin(yaw_rad), 0.0])
    b2 = np.cross(b3, b1c)
    b2 /= np.linalg.norm(b2)
    return np.stack([np.cross(b2, b3), b2, b3], axis=1)


def static_tensions(q: np.ndarray, engaged: np.ndarray, payload_mass_kg: float) -> np.ndarray:
    """Least-norm tensions along q holding the payload still (W T = -m_p g)."""
    t = np.zeros(q.shape[0])
    idx = np.flatnonzero(engaged)
    if idx.size == 0:
        return t
    w = np.array([0.0, 0.0, payload_mass_kg * GRAVITY_M_S2])
    t[idx] = np.linalg.lstsq(q[idx].T, w, rcond=None)[0]
    return t


def initial_state(cfg: Config, p: SystemParams) -> State:
    """The scenario's initial conditions ([initial]), see config.InitialSection."""
    ini = cfg.scenario.initial
    quat = quat_from_euler(0.0, 0.0, np.radians(ini.yaw_deg))
    rp = np.asarray(ini.payload_pos_m, float)
    g = cfg.scenario.world.ground.height_m
    if cfg.payload is None:
        # UAVs 2 m apart along +x from payload_pos_m (the origin of the row); the placeholder
        # payload rests 5 m behind them.
        pos = rp + np.arange(p.n)[:, None] * np.array([2.0, 0.0, 0.0])
        if ini.kind == "ground":
            pos[:, 2] = g + p.U[:, ph.U_GEAR]
        s = make_state(
            p,
            pos,
            [rp[0] - 5.0, rp[1], g],
            uav_quat=np.broadcast_to(quat, (p.n, 4)),
            engaged=np.zeros(p.n, bool),
            hover_payload=ini.kind == "airborne",
        )
        if ini.kind == "ground":
            s.rotor_speed[:] = 0.0
        return s
    q = initial_directions(cfg)
    L = p.tether_length_m[:, None]
    if ini.kind == "airborne":
        # the tie points at the tethers' length (the UAVs level: the hover tilt moves a tie
        # off the centre of mass by its offset times the tilt)
        level = np.broadcast_to(quat, (p.n, 4))
        ties = np.einsum("nij,nj->ni", _rotations(level), p.attachment_m)
        return make_state(p, rp + L * q - ties, rp, uav_quat=level)
    rp = np.array([rp[0], rp[1], g])
    horizontal = q.copy()
    horizontal[:, 2] = 0.0
    pos = rp + L * horizontal
    pos[:, 2] = g + p.U[:, ph.U_GEAR]
    s = make_state(
        p,
        pos,
        rp,
        uav_quat=np.broadcast_to(quat, (p.n, 4)),
        engaged=np.zeros(p.n, bool),
        hover_payload=False,
    )
    s.rotor_speed[:] = 0.0
    return s


class Physics:
    """Steps a State with inputs held over the step; reports tensions, accelerations,
    contacts and the tethers' transitions."""

    def __init__(self, p: SystemParams, state: State):
        self.p = p
        self.state = state
        self.step_count = 0
        self.steps_done = 0  # by the last `step` call
        if p.integrator not in ("rk4", "euler"):
            raise ValueError(f"integrator {p.integrator!r}: rk4 or euler")
        self._rk4 = p.integrator == "rk4"
        n = p.n
        self._tension = np.zeros(n)
        self._accel = np.zeros((n + 1, 3))
        self._contact = np.zeros(n + 1)
        self._dropped = np.zeros(n, dtype=bool)
        self._engaged_now = np.zeros(n, dtype=bool)
        self._no_force = np.zeros((n + 1, 3))
        self._wind = np.zeros((n + 1, 3))  # a wind for all bodies (or none), spread to each
        # Reused every step: valid until the next call (copy what you keep).
        self._in_contact = np.full(n + 1, -1, dtype=np.int8)  # not known before a step
        self._flipped = np.zeros(n + 1, dtype=bool)
        self._impulse = np.zeros(n)
        self._none_n, self._none_bodies = np.zeros(n, bool), np.zeros(n + 1, bool)
        self._no_impulse = np.zeros(n)
        for a in (self._none_n, self._none_bodies, self._no_impulse):
            a.flags.writeable = False
        self._work = ph.StepWork(n, state.y.shape[0]).args()  # a step's temporaries
        # evaluate's, reused the same way (apart from step's: a step's outputs stay valid)
        self._dy = np.empty_like(state.y)
        self._eval = ph.StepOutputs(
            np.zeros(n), np.zeros((n + 1, 3)), np.zeros(n + 1), self._none_n, self._none_n,
            self._none_bodies, self._no_impulse,
        )  # fmt: skip
        ev = self._eval
        self._eval_args = (self._dy, ev.tension_n, ev.accel_m_s2, ev.contact_n)
        self.evaluated: ph.StepOutputs | None = None  # step's evaluate_end
        self._outputs = ph.StepOutputs(
            self._tension,
            self._accel,
            self._contact,
            self._dropped,
            self._engaged_now,
            self._flipped,
            self._impulse,
        )
        # step's arguments around the inputs: the same arrays every call, gathered once
        # (looking them up cost about 1.5 µs a call, a step's compute 4-5 µs at N = 3)
        s = state
        self._head = (self._rk4, s.y, p.dt_s, p.n, p.U, p.G)
        self._tail = (
            s.engaged,
            self._tension,
            self._accel,
            self._contact,
            self._dropped,
            self._engaged_now,
            self._in_contact,
            self._flipped,
            self._impulse,
            *self._work,
        )

    def _per_body(self, wind_m_s) -> np.ndarray:
        """The wind at each body, (N + 1, 3) ENU m/s (UAVs, then the payload), from one
        vector for all or one per body."""
        if type(wind_m_s) is np.ndarray and wind_m_s.ndim == 2 and wind_m_s.dtype == float:
            return wind_m_s  # the world's (its environment gives one per body)
        w = 0.0 if wind_m_s is None else np.asarray(wind_m_s, dtype=float)
        if np.ndim(w) == 2:
            return w
        self._wind[:] = w
        return self._wind

    def step(
        self,
        rotor_cmd: np.ndarray,
        wind_m_s=None,
        force_n=None,
        steps: int = 1,
        evaluate_end: bool = False,
    ) -> ph.StepOutputs:
        """`steps` steps with the inputs held (one by default), fewer if something changes
        (a tether's mode, a ground contact): the outputs of the last one, and `steps_done`
        says how many. wind_m_s: one ENU vector for all bodies or one per body (N + 1, 3).
        `evaluate_end`: if all `steps` were done, `evaluate`'s outputs at the state they end
        in are made in the same compiled call, and `evaluated` (valid until the next step)
        holds them; else `evaluated` is None."""
        self.steps_done, self._outputs.changes = ph.steps_and_engage(
            steps,
            evaluate_end,
            self._eval_args,
            *self._head,
            rotor_cmd,
            self._per_body(wind_m_s),
            self._no_force if force_n is None else force_n,
            *self._tail,
        )
        self.step_count += self.steps_done
        self.evaluated = self._eval if evaluate_end and self.steps_done == steps else None
        return self._outputs

    def evaluate(self, rotor_cmd: np.ndarray, wind_m_s=None, force_n=None) -> ph.StepOutputs:
        """Tensions, accelerations and contacts at the current state (no step), valid until
        the next call (copy what you keep)."""
        p, s, out = self.p, self.state, self._eval
        ph.derivative(
            s.y,
            p.n,
            p.U,
            p.G,
            rotor_cmd,
            self._per_body(wind_m_s),
            self._no_force if force_n is None else force_n,
            s.engaged,
            self._dy,
            out.tension_n,
            out.accel_m_s2,
            out.contact_n,
        )
        return out  # no step: nothing dropped, engaged or flipped (shared, read-only)

    def break_tether(self, i: int) -> None:
        """Tether i (0-based) parts for good: slack now, and never taut again (a line of
        infinite length carries nothing)."""
        self.state.engaged[i] = False
        self.p.U[i, ph.U_LEN] = np.inf
        self.p.U[i, ph.U_BROKEN] = 1.0  # a lumped-mass line parts at its UAV

    def hover_command(self) -> np.ndarray:
        """The rotor command that keeps the current rotor speeds (open-loop hold)."""
        return self.state.rotor_speed.copy()
