"""The scenario file's schema: one model per section, the backends' sections added by
scenario_model(), and Config (a scenario with its profiles resolved)."""

from __future__ import annotations

import dataclasses
import functools
import ipaddress
import json
import re
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    Field,
    create_model,
    field_validator,
)

from .fields import (
    Accel,
    Altitude,
    Angle,
    AngularFrequencyVec,
    Coefficient,
    ConfigError,
    DirectionVec,
    Duration,
    Force,
    ForceVec,
    Gain,
    Inclination,
    Latency,
    Length,
    Mass,
    Name,
    ParamValue,
    PhaseVec,
    Position,
    PositionVec,
    PositiveAccel,
    RateHz,
    SignedInclination,
    Speed,
    Speedup,
    SpeedVec,
    StepResolved,
    TimeOffset,
    Weight,
    _Strict,
)
from .profiles import (
    ImuProfile,
    PayloadProfile,
    UavProfile,
)

# ---- scenario ---------------------------------------------------------------------------


class UavSection(_Strict):
    profile: str
    count: Annotated[int, Field(ge=1, le=64)]


class PayloadSection(_Strict):
    profile: str
    mass_kg: Mass | None = None  # over the profile's: a heavier load on the same rig


class TethersSection(_Strict):
    # one per UAV; 0.1 m: shorter, the payload hangs in the rotors' wash; 1 km: beyond the
    # longest lines tethered UAVs fly on (a few hundred metres)
    length_m: list[Annotated[float, Field(ge=0.1, le=1000.0)]]
    tension_min_n: Force = 0.5  # T_min of eq. 4: keeps a tether taut
    # Axial stiffness EA / L of each tether, for the peak tension a snatch (slack -> taut)
    # would reach on a real line: the world's tethers are rigid, and record the impulse
    # J; the peak is J sqrt(k / μ), μ the UAV's and payload's reduced mass (a spring's
    # impact). 10 kN/m: about a 1 m, 2 mm nylon line (E ≈ 3 GPa); set it for your line.
    # Up to 1e9 N/m: a short steel cable's is about 1e8.
    stiffness_n_m: Annotated[float, Field(gt=0, le=1e9)] = 10_000.0
    # The line model. 1 segment: massless, of fixed length, taut or slack (the paper's
    # tether, eq. 1-2). K > 1: a lumped-mass line of K spring-damper segments that pull and
    # never push (axial stiffness K * stiffness_n_m each), its mass and cross-flow drag on
    # its K - 1 interior nodes (docs/world.md "Tethers as lines").
    segments: Annotated[int, Field(ge=1, le=64)] = 1
    mass_per_length_kg_m: Annotated[float, Field(ge=0, le=1.0)] = 0.0
    diameter_m: Annotated[float, Field(ge=0, le=0.05)] = 0.0
    # a circular cylinder across the flow at a line's Reynolds numbers (1e2-1e5): 1.0-1.2
    # (Hoerner, Fluid-Dynamic Drag, 1965, fig. 3-9); the flow along the line is not modelled
    drag_coefficient: Annotated[float, Field(ge=0, le=3.0)] = 1.2
    # of a segment's axial mode: chosen (a line's internal damping is not published for
    # these lines); it damps the stiff segments' ringing, not the payload's swing
    axial_damping_ratio: Annotated[float, Field(ge=0, le=2.0)] = 0.1
    # where each tether is attached, body FLU from the UAV's centre of mass (the paper's
    # outdoor quadrotors carry it on their tripod, section 6): its moment acts on the UAV
    # (0: at the centre of mass, the paper's model, eq. 26), with either line model
    attachment_m: Annotated[
        list[Annotated[float, Field(ge=-2.0, le=2.0)]], Field(min_length=3, max_length=3)
    ] = [0.0, 0.0, 0.0]


class FormationSection(_Strict):
    """Nominal tether directions (the planner's starting formation) and its constraints."""

    inclination_deg: list[Inclination]  # from +z, one per UAV
    azimuth_deg: list[Angle]  # from +x toward +y, one per UAV
    min_tether_angle_deg: Annotated[float, Field(ge=0, lt=180)] = 30.0  # β of section 3
    # d̃ of Assumption 1: if set, T_max is eq. 12's worst case instead of eq. 7.
    disturbance_bound_m_s2: Accel | None = None
    # The planner's pull toward the nominal formation (w of w Σ ||T_i - T_i°||², 0 = off)
    hold_weight: Weight = 0.0


class SinusoidTrajectory(_Strict):
    """r(t) = offset + amplitude * sin(omega t + phase), per axis of F0 (z up)."""

    kind: Literal["sinusoid"]
    amplitude_m: PositionVec
    omega_rad_s: AngularFrequencyVec
    phase_rad: PhaseVec = [0.0, 0.0, 0.0]
    offset_m: PositionVec = [0.0, 0.0, 0.0]


class PlanSection(_Strict):
    duration_s: Duration = 120.0
    # a sample a second is the coarsest a flight's motion could be planned on
    rate_hz: Annotated[float, Field(ge=1.0, le=10_000.0)] = 100.0


class AnalysisSection(_Strict):
    """The paper's configuration cases (section 2.3); defaults are the paper's values."""

    payload_masses_kg: list[Mass] = [0.5, 1.0, 1.5, 2.0]
    # Cases two (the first) and three, from the vertical: the paper's C1 = [π/3, π/4, π/6,
    # π/12] are elevations above the horizontal, as case one's angles are (its text: C1
    # smaller, the UAVs "bloom" apart), so these are 90° - C1 (docs/model.md)
    inclinations_deg: list[Inclination] = [30.0, 45.0, 60.0, 75.0]
    azimuths_deg: list[Angle] = [0.0, 120.0, -120.0]  # case two
    planar_inclinations_deg: list[SignedInclination] = [60.0, 0.0, -60.0]  # case one, signed
    accelerations_m_s2: list[Accel] = [0.0, 2.0, 4.0]  # case four, magnitudes
    accel_direction: DirectionVec = [1.0, 0.0, 0.0]
    tension_min_n: Force = 0.0


class GroundSection(_Strict):
    enabled: bool = True
    height_m: Position = 0.0  # the ground plane's z in F0
    # natural frequency of a body on the contact spring
    contact_frequency_hz: StepResolved = 30.0
    damping_ratio: Coefficient = 0.9
    friction: Coefficient = 0.6  # Coulomb coefficient


class ScriptedSection(_Strict):
    """UAVs flown by a script inside the world instead of by an autopilot over the bus."""

    uavs: list[Annotated[int, Field(ge=1)]]  # UAV ids, 1..N
    kind: Literal["hold"] = "hold"  # hold the initial position (truth feedback: a test rig)


class WorldSection(_Strict):
    physics_rate_hz: Annotated[int, Field(ge=10, le=100_000)] = 1000
    # The world takes one actuator command per UAV per control frame; divides physics_rate_hz.
    control_rate_hz: RateHz = 500
    integrator: Literal["rk4", "euler"] = "rk4"
    baumgarte: bool = True
    baumgarte_alpha_per_s: StepResolved = 20.0  # α of eq. 32
    baumgarte_beta_per_s: StepResolved = 20.0  # β of eq. 32
    # (sea level 1.225; where multirotors fly 0.4-1.4; 5 leaves room for a test)
    air_density_kg_m3: Annotated[float, Field(gt=0, le=5.0)] = 1.225
    mode: Literal["lockstep", "realtime"] = "lockstep"
    speedup: Speedup = 1.0  # realtime mode: sim seconds per wall second
    # realtime mode: the world's threads ask Linux for SCHED_FIFO at this priority (1-99; 0:
    # never), as a flight stack's loop does; refused (not root, no CAP_SYS_NICE) the run
    # goes on at normal priority and world_summary.json says why. Measured here: 97-152
    # frames over a control period late in 30 s of tracking at normal priority, 2 with it.
    # 49: below the kernel's interrupt threads (50), with room below it for a level per
    # agent ([agent] realtime_priority).
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = 49
    # lockstep mode: the world's threads ask for this nice value (-20..19; 0: leave it).
    # Nothing has a deadline there, but the world's loop is the run's pace (its thread busy
    # about 90 % of a rehearsal's wall time with three UAVs, waiting on the agents the rest),
    # and at the agents' and the ground station's priority they preempted it mid-frame. Not
    # SCHED_FIFO: a world that no agent holds back any more steps flat out, and at a realtime
    # priority it starved the run's other processes (a second run on the machine, the
    # launcher that stops it). Measured here: real-time factor 9.4-9.9 at 0, 10.4-10.6 at
    # -10 (SCHED_FIFO 10: 9.9-10.3). Granted to root or CAP_SYS_NICE; refused, the run goes
    # on and world_summary.json says why.
    lockstep_nice: Annotated[int, Field(ge=-20, le=19)] = -10
    lockstep_timeout_s: Duration = 2.0  # per frame, once every autopilot has answered once
    # for every autopilot's first answer: from the world's start when it runs alone; under
    # `tetherlab run`, from the moment every process of the run is ready
    startup_timeout_s: Duration = 60.0
    # `tetherlab run`: a process still starting (compiling, planning, booting) that shows no
    # sign of progress (a BUSY line, any output) for this long is stuck; counted from its
    # last sign, however long the whole start-up takes. Chosen: a first run's slowest
    # silent step (one kernel's compile) took a few seconds here, tens on a loaded machine
    startup_idle_s: Duration = 120.0
    # `tetherlab run`: sim time advancing less than 1 % of the wall time for this long is a
    # stalled run (a hung process): it fails, naming the stall
    stall_timeout_s: Duration = 60.0
    truth_rate_hz: RateHz = 100
    # realtime mode: a run that fell behind the wall clock is `degraded` (gcs/verdict.py):
    # its real-time factor more than this fraction below speedup, any stall, or a larger
    # share than realtime_max_late_share of the world's frames late by over a control
    # period (deadline misses) or of an agent's tracking ticks passed over. Both chosen
    # (no source): the figures a run on a quiet machine kept here, with room
    realtime_rtf_tolerance: Annotated[float, Field(gt=0, lt=1)] = 0.02
    realtime_max_late_share: Annotated[float, Field(ge=0, le=1)] = 0.01
    ground: GroundSection = GroundSection()
    scripted: ScriptedSection | None = None


class InitialSection(_Strict):
    """airborne: payload at payload_pos_m, UAVs at r_p + L_i q_i0 (the formation), taut,
    hovering; ground: payload resting at payload_pos_m's x, y on the ground, each UAV landed
    at the same horizontal offset L_i sin(θ_i) (tethers slack)."""

    kind: Literal["airborne", "ground"] = "airborne"
    payload_pos_m: PositionVec = [0.0, 0.0, 0.0]
    yaw_deg: Angle = 0.0


class GustSection(_Strict):
    """A 1 - cos discrete gust (MIL-F-8785C shape) of peak velocity peak_m_s."""

    start_s: TimeOffset
    duration_s: Duration
    peak_m_s: SpeedVec


class ForceSection(_Strict):
    body: str  # "payload" or "uav<i>"
    start_s: TimeOffset
    duration_s: Duration
    force_n: ForceVec  # F0


class WindSection(_Strict):
    steady_m_s: SpeedVec = [0.0, 0.0, 0.0]
    # Dryden turbulence (MIL-F-8785C, low altitude): wind speed at 20 ft, 0 = none.
    turbulence_w20_m_s: Speed = 0.0
    # The altitude the turbulence is built for (L and σ depend on it); none: the UAVs'
    # flight altitude over the ground while tracking (scenario.flight_altitude_m), not where
    # they start (a ground start gave a 3 m field for a 10 m flight: its bandwidth 3.5x high)
    turbulence_altitude_m: Length | None = None
    turbulence_rate_hz: RateHz = 100
    gusts: list[GustSection] = []


class DisturbanceSection(_Strict):
    """d_i of eqs. 2 and 34 on every UAV: a Gauss-Markov force per axis (world/disturbance.py)."""

    uav_force_sigma_n: Force = 0.0
    correlation_time_s: Duration = 1.0
    rate_hz: RateHz = 100


class SensorsSection(_Strict):
    """Sensor profiles (built-in names or .toml paths). Each UAV carries `imu` and every
    `position` sensor; `payload` sensors see the payload (validation only)."""

    imu: str | None = "imu"
    imu_rate_hz: RateHz | None = None  # overrides the IMU profile's rate
    position: list[str] = ["rtk"]
    payload: list[str] = ["uwb"]


def _zenoh_endpoint(value: str | None) -> str | None:
    """Zenoh's locator: PROTO/HOST:PORT (tcp/127.0.0.1:7447, tcp/[::1]:7447), or
    unixsock-stream/PATH; `?metadata` and `#config` may follow."""
    if value is None:
        return value
    proto, sep, addr = value.partition("/")
    addr = addr.split("#", 1)[0].split("?", 1)[0]
    if not sep or proto not in (*ZENOH_PROTOCOLS, "unixsock-stream"):
        raise ValueError(
            f"expected PROTO/HOST:PORT with PROTO one of {', '.join(ZENOH_PROTOCOLS)}, "
            "or unixsock-stream/PATH"
        )
    if proto == "unixsock-stream":
        if not addr:
            raise ValueError("expected unixsock-stream/PATH")
        return value
    host, _, port = addr.rpartition(":")
    if not host or not port.isdigit() or int(port) > 65535:
        raise ValueError("expected PROTO/HOST:PORT, PORT 0..65535")
    return value


def _host(value: str) -> str:
    try:
        ipaddress.ip_address(value)
    except ValueError:
        if not HOSTNAME.fullmatch(value):
            raise ValueError("expected an IP address or a host name") from None
    return value


ZENOH_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
HOSTNAME = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?(?:\.[A-Za-z0-9-]{1,63})*")


class BusSection(_Strict):
    """Zenoh. Default: peers on loopback, the world listening, no multicast scouting."""

    run: Name = "default"  # the <run> of every key
    world_endpoint: str = "tcp/127.0.0.1:7447"
    router: str | None = None  # connect every process to this zenohd endpoint instead
    # A secured bus: mutual TLS between the run's roles and an access policy by role
    # (docs/bus.md). The directory `tetherlab certs DIR --uavs N` writes (relative to this file);
    # endpoints are then tls/HOST:PORT.
    certs_dir: str | None = None

    _check_endpoints = field_validator("world_endpoint", "router")(_zenoh_endpoint)


class AutopilotSection(_Strict):
    """The built-in autopilot: dialect, MAVLink endpoints, geodetic origin, parameters."""

    dialect: Literal["ardupilot", "px4"] = "ardupilot"
    bind: str = "127.0.0.1"
    _check_bind = field_validator("bind")(_host)
    # UAV I serves MAVLink on TCP tcp_base_port + 10 (I - 1), as ArduPilot SITL -I{I-1};
    # 0 = no TCP server.
    tcp_base_port: Annotated[int, Field(ge=0, le=65000)] = 5760
    # Further peers, "HOST:PORT", sent to from UAV I at PORT + 10 (I - 1) (e.g. a GCS on 14550).
    udp_out: list[str] = []
    # The world's ENU origin on the globe (ArduPilot SITL's default home, CMAC).
    origin_lat_deg: Annotated[float, Field(ge=-90, le=90)] = -35.363261
    origin_lon_deg: Annotated[float, Field(ge=-180, le=180)] = 149.165230
    origin_alt_m: Altitude = 584.0
    signing_key_hex: str | None = None  # 32-byte MAVLink 2 signing key, 64 hex digits
    position_source: Literal["auto", "optitrack", "rtk", "gps"] = "auto"
    params: dict[str, ParamValue] = {}


class EsoSection(_Strict):
    """Eq. 35's gains; defaults are section 5's (exponents: see agents/observer.py)."""

    g11: Gain = 5.0
    g21: Gain = 20.0
    g31: Gain = 50.0
    g12: Gain = 5.0
    g22: Gain = 20.0
    g32: Gain = 50.0
    a11: Annotated[float, Field(gt=0.5, lt=1)] = 0.9
    a12: Annotated[float, Field(gt=1, lt=2)] = 1.1
    t_u_s: TimeOffset = 1.0  # θ switches at t_u after tracking starts


class AgentSection(_Strict):
    """The onboard computer: rate, controller, and its MAVLink link."""

    rate_hz: Annotated[int, Field(ge=1, le=100)] = 10
    controller: Literal["eso", "pid"] = "eso"
    k1: Gain = 1.0  # eq. 37 (section 5)
    k2: Gain = 2.0
    eso: EsoSection = EsoSection()
    # The PID baseline's gains: chosen (the paper names a "traditional PID" on position and
    # velocity, no gains): an error dynamics of ω_n ≈ 1.4 rad/s, ζ ≈ 0.53, a slow integral
    pid_kp: Gain = 2.0
    pid_kd: Gain = 1.5
    pid_ki: Weight = 0.5
    # The PID's velocity when the positioning measures none (motion capture): its own
    # constant-velocity Kalman filter on the measured position (agents/velocity.py), driven by
    # white acceleration of this σ; the position's σ is the sensor profile's.
    pid_accel_sigma_m_s2: PositiveAccel = 2.0
    # What the autopilot can fly: both controllers' commands are saturated to this, and the
    # ESO is fed the saturated command (it would otherwise take the shortfall for a
    # disturbance and wind up). Horizontal norm; vertical either way. Chosen: about 27° of
    # tilt, inside ArduCopter's ANGLE_MAX of 30°.
    accel_max_xy_m_s2: PositiveAccel = 5.0
    accel_max_z_m_s2: PositiveAccel = 5.0
    # The autopilot's lag from an acceleration target to the acceleration (its tilt loop):
    # the ESO is fed the command through this first-order lag, so that it does not take the
    # lag for a disturbance and oscillate with it at 10 Hz (docs/agents.md). 0: no lag model.
    # Chosen: about the built-in autopilot's (docs/agents.md), not a vehicle's measured one.
    autopilot_lag_s: Latency = 0.1
    # pymavlink connection string of UAV I's autopilot; {port} is 5760 + 10 (I - 1) (or the
    # autopilot's tcp_base_port + 10 (I - 1)).
    mavlink_url: str = "tcp:127.0.0.1:{port}"
    # Where the agent's own position comes from: the world's stream of that sensor, whose
    # samples come with the agent's ticks ("auto": the scenario's motion capture, RTK or GPS,
    # in that order; refused with no position sensor), or "mavlink": the autopilot's
    # LOCAL_POSITION_NED (a real vehicle; the agent then keeps wall-clock time).
    position_source: Literal["auto", "optitrack", "rtk", "gps", "mavlink"] = "auto"
    # Sim time the autopilot may take to accept the offboard mode and arming (ArduPilot
    # refuses both until its EKF has converged; ardupilot.arming_allowance_s sets this).
    arm_timeout_s: Duration = 30.0
    # Time the agent waits for its first position (a vehicle's LOCAL_POSITION_NED comes
    # once its EKF has an origin: ArduCopter SITL boots when its first client connects).
    position_timeout_s: Duration = 30.0
    # Wall time the agent keeps trying to connect to its autopilot's MAVLink endpoint (an
    # onboard computer boots before its autopilot; containers start in any order).
    connect_timeout_s: Duration = 120.0
    # realtime mode (and a vehicle elsewhere, on the wall clock): from its flight's start to
    # its landing the agent's threads ask Linux for SCHED_FIFO (0: never), the last agent
    # at this priority and each other one a level of its own above it, agent 1 highest, all
    # below the world's [world] realtime_priority (shared evenly where there are more
    # agents than levels): above every normal process, so a tick is not queued behind the
    # ground station or a build; below the world, whose frames have a 5 ms deadline (above
    # it, three agents' ticks held world frames 5-8 ms late); a level each, so the agents
    # take a tick they all get at once in the same order every tick. Measured here: agent
    # tick jitter p99 9.6-12.8 ms at normal priority, 2.8-4.6 ms with it at N = 3; at
    # N = 16 the median agent's 8.4-12.6 ms at one shared level, 3.0-4.1 ms with a level
    # each (docs/vehicle-loop.md).
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = 1
    # While tracking, no new position for this long (an outage, a link down) and the agent
    # sends no more targets until one comes: then the autopilot's own failsafe acts (its
    # GUIDED timeout, PX4's offboard loss), not a command from a guessed position.
    position_loss_s: Duration = 1.0


class MissionSection(_Strict):
    """What the ground station sequences, in sim time: take off (a ground start) and fly to
    the formation's start, hold it, track for track_s, land, disarm. An airborne start (the
    paper's simulation) is already in formation: tracking starts at track_at_s."""

    # tracking starts this long after the mission (the payload plan's t = 0); the mission
    # starts when every agent is ready (sim time 0 in lockstep with built-in autopilots)
    track_at_s: TimeOffset = 15.0
    track_s: Duration = 60.0  # then tracks this long, then lands
    land_timeout_s: Duration = 60.0  # sim time allowed from the land command to disarmed


class ReportSection(_Strict):
    """The steady-state window of the report (eqs. 48-49, Table 2): from settle_s after
    tracking starts to the end of tracking."""

    settle_s: TimeOffset = 10.0
    # a run whose UAV tracks worse than this (mean over the window) is `degraded`, not
    # `completed` (tetherlab.gcs.verdict): the paper's errors are centimetres
    max_mean_error_m: Length = 0.5


FAULT_KINDS = ("link_down", "link_burst", "sensor_outage", "tether_break", "agent_kill")
# the faults that last a stated time; the others are for good (docs/faults.md)
TIMED_FAULTS = ("link_down", "link_burst", "sensor_outage")


class FaultSection(_Strict):
    """A fault injected on purpose (docs/faults.md). at_s counts from the start of tracking
    (the mission's track_at_s), the same moment in lockstep and realtime, with every
    autopilot (a SITL's boot moves the start in sim time)."""

    kind: Literal[FAULT_KINDS]
    uav: Annotated[int, Field(ge=1)]
    at_s: TimeOffset
    duration_s: Duration | None = None  # link_down, link_burst, sensor_outage
    # link_burst: each position sample lost with this probability, the others this late
    loss: Annotated[float, Field(ge=0, le=1)] = 0.0
    delay_s: Latency = 0.0
    # sensor_outage: which of the scenario's position sensors stops measuring the UAV
    sensor: Literal["optitrack", "rtk", "gps"] | None = None


# The scenario's sections but its backends' (`scenario_model` adds theirs). No docstring:
# the configuration reference prints a model's, and the top level has none.
class ScenarioBase(_Strict):
    name: Name
    description: str = ""
    seed: Annotated[int, Field(ge=0)] = 0  # numpy's generators take no negative seed
    uav: UavSection
    payload: PayloadSection  # profile = "none": UAVs without tethers or payload
    # Required with a payload, absent without one:
    tethers: TethersSection | None = None
    formation: FormationSection | None = None
    trajectory: SinusoidTrajectory | None = None
    # Desired UAV trajectories given directly (the indoor experiment), one per UAV. Without
    # them the agents derive r_id from the payload trajectory and the formation.
    uav_trajectories: list[SinusoidTrajectory] | None = None
    plan: PlanSection = PlanSection()
    analysis: AnalysisSection = AnalysisSection()
    world: WorldSection = WorldSection()
    initial: InitialSection = InitialSection()
    wind: WindSection = WindSection()
    disturbance: DisturbanceSection = DisturbanceSection()
    forces: list[ForceSection] = []
    sensors: SensorsSection = SensorsSection()
    bus: BusSection = BusSection()
    autopilot: AutopilotSection = AutopilotSection()
    agent: AgentSection = AgentSection()
    mission: MissionSection = MissionSection()
    report: ReportSection = ReportSection()
    faults: list[FaultSection] = []


_SCENARIO_MODELS: dict[tuple, type[ScenarioBase]] = {}


def scenario_model() -> type[ScenarioBase]:
    """The scenario's schema: ScenarioBase and a section `[KIND]` for every registered backend
    that has one (tetherlab/backends/), made once for each set of backends."""
    from .. import backends

    sections = {k: b.section for k, b in backends.registered().items() if b.section is not None}
    key = tuple(sections.items())
    model = _SCENARIO_MODELS.get(key)
    if model is None:
        fields: dict[str, Any] = {k: (v, v()) for k, v in sections.items()}
        model = create_model("Scenario", __base__=ScenarioBase, **fields)
        _SCENARIO_MODELS[key] = model
    return model


# a loaded scenario's type, for annotations: an instance of scenario_model(), which adds the
# backends' sections ([ardupilot], [px4], a plugin's) to these
Scenario = ScenarioBase


@dataclass(frozen=True)
class Config:
    """A scenario with its profiles resolved."""

    path: Path
    scenario: Scenario
    uav: UavProfile
    payload: PayloadProfile | None  # None: no payload, no tethers
    imu: ImuProfile | None = None
    position_sensors: tuple = ()  # OptiTrackProfile | RtkProfile | GpsProfile
    payload_sensors: tuple = ()  # UwbProfile
    overrides: dict = dataclasses.field(default_factory=dict)  # --set KEY=VALUE, applied

    @property
    def n_uavs(self) -> int:
        return self.scenario.uav.count

    @functools.cached_property
    def agent_position_source(self) -> str:
        """The stream an agent positions on ([agent] position_source; "auto": motion capture,
        else RTK, else GPS, whichever the scenario carries): the world hands it to agent I
        with its ticks. "mavlink": the vehicle's own estimate, no stream of the world."""
        kinds = [p.kind for p in self.position_sensors]
        src = self.scenario.agent.position_source
        if src == "auto":
            src = next((k for k in ("optitrack", "rtk", "gps") if k in kinds), None)
            if src is None:
                raise ConfigError(
                    f"{self.path}: key 'agent.position_source' = 'auto': the scenario's "
                    "sensors.position is empty; give it a sensor, or position the agents "
                    "on their vehicles' own estimate ('mavlink')"
                )
        elif src != "mavlink" and src not in kinds:
            raise ConfigError(
                f"{self.path}: key 'agent.position_source' = {src!r}: the scenario's "
                f"sensors carry {sorted(kinds)}"
            )
        return src

    @functools.cached_property  # a frozen config: once (an agent checks every tick's)
    def world_id(self) -> int:
        """A 32-bit digest of what a vehicle must share with its world (the scenario's name,
        UAV count and profile, tether lengths, physics and control rates): every Clock
        carries it, so an autopilot or agent refuses the clock of a world of another
        scenario on the same run name and endpoint (a leftover run), by name."""
        sc = self.scenario
        ident = [
            sc.name,
            self.n_uavs,
            self.uav.name,
            sc.tethers.length_m if sc.tethers else None,
            sc.world.physics_rate_hz,
            sc.world.control_rate_hz,
        ]
        return zlib.crc32(json.dumps(ident).encode())

    def resolved(self) -> dict:
        """Everything the run used, profiles included, as plain JSON data."""

        def dump(x):
            return None if x is None else x.model_dump(mode="json")

        return {
            "path": str(self.path),
            "overrides": self.overrides,
            "scenario": dump(self.scenario),
            "uav": dump(self.uav),
            "payload": dump(self.payload),
            "imu": dump(self.imu),
            "position_sensors": [dump(p) for p in self.position_sensors],
            "payload_sensors": [dump(p) for p in self.payload_sensors],
        }

    def with_scenario(self, **update) -> Config:
        """A copy with top-level scenario sections replaced (already validated values)."""
        return dataclasses.replace(self, scenario=self.scenario.model_copy(update=update))

    def with_every_uav_holding(self) -> Config:
        """A copy whose world flies every UAV itself, holding its start (`world --script
        hold`): the world alone, with no autopilot or agent."""
        scripted = ScriptedSection(uavs=list(range(1, self.n_uavs + 1)), kind="hold")
        return self.with_scenario(
            world=self.scenario.world.model_copy(update={"scripted": scripted})
        )
