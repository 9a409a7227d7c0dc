"""Run configuration: TOML files loaded into typed, validated models.

A scenario file names its vehicle and payload profiles: a bare name ("qdrone") is a profile
shipped in tetherlab/profiles/, anything ending in .toml is a path relative to the file that
names it. Every error is a ConfigError naming the file, the key and the value.
"""

from __future__ import annotations

import dataclasses
import functools
import ipaddress
import json
import math
import re
import tomllib
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
)

from .model.tension import GRAVITY_M_S2

PROFILE_DIR = Path(__file__).parent / "profiles"

# unbounded: a scenario's or a profile's float takes one of the physical ranges below
Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


# ---- physical ranges ----------------------------------------------------------------------
# Every float of a scenario or a profile lies in a range a real rig could need, the reason
# beside it: a typo or a hostile value is refused at its key, not deep in a run (a 1e308 m
# tether planned an infinite thrust; a 1e308 s plan overflowed the world's step count).
POSITION_RANGE_M = 100_000.0  # from the origin, per axis: what the bus decoder takes (docs/bus.md)
# a week: a tethered UAV on ground power flies for days; far inside MAVLink's time_boot_ms
# (49.7 days), which every vehicle's clock counts in
MAX_DURATION_S = 7 * 86_400.0
FORCE_RANGE_N = 100_000.0  # 10 t-force: beyond the thrust of the largest multirotors
ACCEL_RANGE_M_S2 = 16 * 9.80665  # an IMU's full scale (±16 g), as the bus decoder's
GYRO_RANGE_RAD_S = math.radians(2000.0)  # an IMU's full scale, as the bus decoder's
SPEED_RANGE_M_S = 100.0  # beyond the strongest gusts measured near the ground
GAIN_MAX = 1e6  # a controller's or observer's gain: far beyond it every command saturates
# A float parameter of an autopilot travels as MAVLink's float32 (PARAM_SET's param_value).
FLOAT32_MAX = 3.4028234663852886e38

Position = Annotated[float, Field(ge=-POSITION_RANGE_M, le=POSITION_RANGE_M)]
PositionVec = Annotated[list[Position], Field(min_length=3, max_length=3)]
Length = Annotated[float, Field(gt=0, le=POSITION_RANGE_M)]  # a distance, an altitude
Duration = Annotated[float, Field(gt=0, le=MAX_DURATION_S)]
TimeOffset = Annotated[float, Field(ge=0, le=MAX_DURATION_S)]  # from a moment of the run
# a sample or a command a minute late is no feedback: a sensor's latency, a link's delay, an
# autopilot's lag
Latency = Annotated[float, Field(ge=0, le=60.0)]
# a gram (a tag) to a tonne (the heaviest multirotors take off at about half of it)
Mass = Annotated[float, Field(ge=0.001, le=1000.0)]
Force = Annotated[float, Field(ge=0, le=FORCE_RANGE_N)]
Thrust = Annotated[float, Field(gt=0, le=FORCE_RANGE_N)]
ForceVec = Annotated[
    list[Annotated[float, Field(ge=-FORCE_RANGE_N, le=FORCE_RANGE_N)]],
    Field(min_length=3, max_length=3),
]
Accel = Annotated[float, Field(ge=0, le=ACCEL_RANGE_M_S2)]
PositiveAccel = Annotated[float, Field(gt=0, le=ACCEL_RANGE_M_S2)]
Speed = Annotated[float, Field(ge=0, le=SPEED_RANGE_M_S)]
SpeedVec = Annotated[
    list[Annotated[float, Field(ge=-SPEED_RANGE_M_S, le=SPEED_RANGE_M_S)]],
    Field(min_length=3, max_length=3),
]
AngularRate = Annotated[float, Field(ge=0, le=GYRO_RANGE_RAD_S)]
MagneticField = Annotated[float, Field(ge=0, le=16.0)]  # gauss: a magnetometer's full scale
# a σ of metres: a GNSS fix without corrections is metres off, never kilometres
PositionNoise = Annotated[float, Field(ge=0, le=1000.0)]
NoiseHV = Annotated[list[PositionNoise], Field(min_length=2, max_length=2)]  # [h, v]
AttitudeNoise = Annotated[float, Field(ge=0, le=math.pi)]
# events a second (outages, fix changes): more is not an event, it is every sample
PerSecond = Annotated[float, Field(ge=0, le=1000.0)]
RateHz = Annotated[int, Field(ge=1, le=100_000)]  # at most the physics rate's ceiling
Gain = Annotated[float, Field(gt=0, le=GAIN_MAX)]
Weight = Annotated[float, Field(ge=0, le=GAIN_MAX)]  # a gain that may be off (0)
Angle = Annotated[float, Field(ge=-360, le=360)]  # degrees: a turn either way
Inclination = Annotated[float, Field(ge=0, le=180)]  # degrees from +z
SignedInclination = Annotated[float, Field(ge=-180, le=180)]
# rad/s: a payload moved faster than 16 Hz is beyond any multirotor's position bandwidth
AngularFrequencyVec = Annotated[
    list[Annotated[float, Field(ge=-100, le=100)]], Field(min_length=3, max_length=3)
]
# rad: a phase counts modulo 2π; two turns either way leave room for any way of writing one
PhaseVec = Annotated[
    list[Annotated[float, Field(ge=-4 * math.pi, le=4 * math.pi)]],
    Field(min_length=3, max_length=3),
]
DirectionVec = Annotated[  # only its direction counts; bounded so its norm cannot overflow
    list[Annotated[float, Field(ge=-1000, le=1000)]], Field(min_length=3, max_length=3)
]
# kg m²: a 30 g micro quadrotor's 1e-5 to a heavy lifter's hundreds
Inertia = Annotated[float, Field(ge=1e-6, le=10_000.0)]
DragArea = Annotated[float, Field(ge=0, le=100.0)]  # m², C_d A: a parachute's is tens
# m: the ground's height under the origin, from the Dead Sea's shore to above Everest
Altitude = Annotated[float, Field(ge=-1000.0, le=10_000.0)]
# 1/s, Hz: a step must resolve it (_check_world), and the physics rate ends at 100 kHz
StepResolved = Annotated[float, Field(gt=0, le=100_000.0)]
Coefficient = Annotated[float, Field(ge=0, le=10.0)]  # damping ratios, friction: real ones < 2
Speedup = Annotated[float, Field(gt=0, le=1000.0)]  # sim seconds per wall second
Pressure = Annotated[float, Field(ge=0, le=100.0)]  # hPa: 100 hPa is a kilometre of height
ParamValue = Annotated[float, Field(ge=-FLOAT32_MAX, le=FLOAT32_MAX)]
# a name that becomes a directory (runs/<name>-<time>), a Zenoh key's chunk
# (tetherlab/<run>/...) or a shipped file's (profiles/ardupilot/<name>.parm): what a
# directory name may be anywhere, neither hidden nor a way out of its parent
NAME_RULE = "1-64 of [A-Za-z0-9._-], not starting with a dot, no '..'"
_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]*")


def name_problem(value: str, max_length: int = 64) -> str | None:
    """Why `value` cannot be a name (None: it can)."""
    if not (_NAME.fullmatch(value) and len(value) <= max_length and ".." not in value):
        return f"expected {NAME_RULE.replace('64', str(max_length))}"
    return None


def _name(value: str) -> str:
    why = name_problem(value)
    if why:
        raise ValueError(why)
    return value


Name = Annotated[str, AfterValidator(_name)]


class ConfigError(Exception):
    """A configuration problem; str() names file, key and value."""


class _Strict(BaseModel):
    # strict: no "1.0" -> 1.0 coercion; ints are still accepted where floats are expected.
    # No nan or inf anywhere (TOML has both): a ground height or a timeout of nan fails
    # seconds into a run, far from its key.
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


# ---- profiles ---------------------------------------------------------------------------


class UavProfile(_Strict):
    """A multi-rotor's parameters as the model and the simulation use them."""

    name: Name
    description: str = ""
    source: str = ""  # where the numbers come from
    mass_kg: Mass
    thrust_max_n: Thrust  # f_max: all rotors at full thrust
    thrust_min_n: Force = 0.0
    inertia_kg_m2: Annotated[list[Inertia], Field(min_length=3, max_length=3)]  # Ixx Iyy Izz
    # l_phi, l_theta of eq. 26: half the roll and pitch motor-to-motor distances. The four
    # rotors of the quad-X sit at (±l_theta, ±l_phi) in the body frame (x forward, y left).
    # (1 cm: under a tiny whoop's; 10 m: beyond a heavy lifter's)
    arm_length_m: Annotated[
        list[Annotated[float, Field(ge=0.01, le=10.0)]], Field(min_length=2, max_length=2)
    ]
    # first-order lag of each rotor's speed (real rotors spin up in 10-100 ms)
    rotor_time_constant_s: Annotated[float, Field(ge=1e-3, le=1.0)] = 0.02
    # Drag torque of a rotor per newton of its thrust (k_m / k_f).
    rotor_yaw_torque_m: Annotated[float, Field(ge=0, le=1.0)] = 0.016  # real ones: cm
    drag_area_m2: DragArea = 0.02  # C_d A of the airframe, for wind and motion drag
    landing_gear_height_m: Annotated[float, Field(ge=0, le=10.0)] = 0.1  # CoM when landed

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2


class PayloadProfile(_Strict):
    name: Name
    description: str = ""
    source: str = ""
    mass_kg: Mass
    drag_area_m2: DragArea = 0.01  # C_d A


class _SensorBase(_Strict):
    name: Name
    description: str = ""
    source: str = ""
    rate_hz: RateHz
    latency_s: Latency = 0.0  # from measurement to publication
    dropout_prob: Annotated[float, Field(ge=0, lt=1)] = 0.0  # each sample lost independently
    # Outages (a motion-capture body occluded, a receiver that loses lock): each UAV's (or
    # tag's) stream stops for an exponentially distributed time of mean outage_mean_s,
    # starting at outage_per_s on average (a two-state Markov chain on the samples).
    outage_per_s: PerSecond = 0.0
    outage_mean_s: Duration = 0.2

    def latency_steps(self, physics_rate_hz: int) -> int:
        """The world publishes a sample measured at step k at step k + this."""
        return int(round(self.latency_s * physics_rate_hz))


class ImuProfile(_SensorBase):
    kind: Literal["imu"]
    accel_noise_m_s2: Accel  # σ per sample, each axis
    gyro_noise_rad_s: AngularRate
    accel_bias_m_s2: Accel = 0.0  # σ of the constant per-run bias, each axis
    gyro_bias_rad_s: AngularRate = 0.0
    accel_bias_walk_m_s2_sqrt_s: Accel = 0.0  # bias random walk
    gyro_bias_walk_rad_s_sqrt_s: AngularRate = 0.0
    mag_noise_gauss: MagneticField = 0.003  # σ per sample, each axis


class OptiTrackProfile(_SensorBase):
    kind: Literal["optitrack"]
    position_noise_m: PositionNoise  # σ, each axis
    attitude_noise_rad: AttitudeNoise  # σ of a small random rotation, each axis


# Satellites a GNSS solution uses, as a receiver reports them (GPS_RAW_INT's
# satellites_visible): each state's count, and per UAV an offset that steps by one now and
# then (a satellite rising, setting or masked by the airframe), at most 2 either way.
Satellites = Annotated[int, Field(ge=0, le=40)]


class RtkProfile(_SensorBase):
    kind: Literal["rtk"]
    # σ [horizontal, vertical] in each RTK state; "none" is a single-point GPS fix.
    fix_noise_m: NoiseHV
    float_noise_m: NoiseHV
    none_noise_m: NoiseHV
    velocity_noise_m_s: Speed = 0.02
    # The share of each state's variance in an error correlated over correlation_time_s (a
    # first-order Gauss-Markov process: multipath makes an RTK fix wander, not jitter); the
    # rest is white. The correlated part is kept in units of the state's σ, so a fix <-> float
    # change makes the error jump with it. 0: white, as before.
    correlated_fraction: Annotated[float, Field(ge=0, le=1)] = 0.0
    correlation_time_s: Duration = 5.0
    # Continuous-time transition rates of the fix -> float -> none chain, per second.
    fix_to_float_per_s: PerSecond = 0.0
    float_to_fix_per_s: PerSecond = 0.2
    float_to_none_per_s: PerSecond = 0.0
    none_to_float_per_s: PerSecond = 0.5
    # per state [fix, float, none] (see Satellites)
    satellites: Annotated[list[Satellites], Field(min_length=3, max_length=3)] = [22, 18, 12]
    satellites_change_per_s: PerSecond = 0.05


class GpsProfile(_SensorBase):
    kind: Literal["gps"]
    noise_m: NoiseHV  # white, [h, v]
    bias_m: NoiseHV  # Gauss-Markov σ
    bias_time_constant_s: Duration = 60.0
    velocity_noise_m_s: Speed = 0.1
    satellites: Satellites = 12
    satellites_change_per_s: PerSecond = 0.05


class UwbProfile(_SensorBase):
    kind: Literal["uwb"]
    # σ [horizontal, vertical]: anchors on the ground see the tag from below, so the vertical
    # error is several times the horizontal (a position's vertical dilution)
    noise_m: NoiseHV


SENSOR_KINDS = {
    "imu": ImuProfile,
    "optitrack": OptiTrackProfile,
    "rtk": RtkProfile,
    "gps": GpsProfile,
    "uwb": UwbProfile,
}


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
    inclinations_deg: list[Inclination] = [60.0, 45.0, 30.0, 15.0]  # case three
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
    # The agents' [agent] realtime_priority (5) is below it.
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = 10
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
    pid_kp: Gain = 2.0
    pid_kd: Gain = 1.5
    pid_ki: Weight = 0.5
    # The PID's velocity when the positioning measures none (motion capture): its own
    # constant-velocity Kalman filter on the measured position (agents/velocity.py), driven by
    # white acceleration of this σ; the position's σ is the sensor profile's.
    pid_accel_sigma_m_s2: PositiveAccel = 2.0
    # What the autopilot can fly: both controllers' commands are saturated to this, and the
    # ESO is fed the saturated command (it would otherwise take the shortfall for a
    # disturbance and wind up). Horizontal norm; vertical either way.
    accel_max_xy_m_s2: PositiveAccel = 5.0
    accel_max_z_m_s2: PositiveAccel = 5.0
    # The autopilot's lag from an acceleration target to the acceleration (its tilt loop):
    # the ESO is fed the command through this first-order lag, so that it does not take the
    # lag for a disturbance and oscillate with it at 10 Hz (docs/agents.md). 0: no lag model.
    autopilot_lag_s: Latency = 0.1
    # pymavlink connection string of UAV I's autopilot; {port} is 5760 + 10 (I - 1) (or the
    # autopilot's tcp_base_port + 10 (I - 1)).
    mavlink_url: str = "tcp:127.0.0.1:{port}"
    # Where the agent's own position comes from: the world's stream of that sensor ("auto":
    # the scenario's motion capture, RTK or GPS, in that order), or "mavlink": the autopilot's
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
    # its landing the agent's threads ask Linux for SCHED_FIFO at this priority (0: never),
    # below the world's [world] realtime_priority: above every normal process, so its tick
    # is not queued behind the ground station or a build, and below the world, whose frames
    # have a 5 ms deadline (above it, three agents' ticks held world frames 5-8 ms late).
    # Measured here: agent tick jitter p99 9.6-12.8 ms at normal priority, 2.8-4.6 ms with
    # it (docs/vehicle-loop.md).
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = 5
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
    from . import backends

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


# ---- loading ----------------------------------------------------------------------------


def _key(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _lookup(data: Any, loc: tuple[Any, ...]) -> Any:
    for part in loc:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return None
    return data


def _validate(model: type[_Strict], data: dict, path: Path) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as err:
        lines = []
        for e in err.errors():
            loc = tuple(e["loc"])
            if e["type"] == "missing":
                lines.append(f"{path}: missing key '{_key(loc)}'")
            elif e["type"] == "extra_forbidden":
                lines.append(f"{path}: unknown key '{_key(loc)}'")
            else:
                val = _lookup(data, loc)
                lines.append(f"{path}: key '{_key(loc)}' = {val!r}: {e['msg']}")
        raise ConfigError("\n".join(lines)) from None


def read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: a directory, not a TOML file") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot be read: {err.strerror or err}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text (byte {err.start}): TOML is UTF-8") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply to be a scenario") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def _profile_path(ref: str, kind: str, referrer: Path, key: str) -> Path:
    """A bare name is a built-in profile; a name ending in .toml is relative to `referrer`."""
    if ref.endswith(".toml"):
        found = (referrer.parent / ref).resolve()
        if not found.exists():
            raise ConfigError(f"{referrer}: key '{key}' = {ref!r}: no such file {found}")
        return found
    why = name_problem(ref)
    if why:  # a bare name is a file name under profiles/: not a way out of it
        raise ConfigError(
            f"{referrer}: key '{key}' = {ref!r}: a built-in profile's name ({why}), or a "
            "path ending in .toml"
        )
    builtin = PROFILE_DIR / kind / f"{ref}.toml"
    if not builtin.exists():
        known = ", ".join(sorted(p.stem for p in (PROFILE_DIR / kind).glob("*.toml")))
        raise ConfigError(
            f"{referrer}: key '{key}' = {ref!r}: no built-in {kind} profile of that name "
            f"(known: {known})"
        )
    return builtin


def load_uav_profile(path: Path) -> UavProfile:
    prof = _validate(UavProfile, read_toml(path), path)
    if prof.thrust_max_n <= prof.hover_thrust_n:
        raise ConfigError(
            f"{path}: key 'thrust_max_n' = {prof.thrust_max_n}: below the hover thrust "
            f"m g = {prof.hover_thrust_n:.3f} N: this UAV cannot fly"
        )
    if prof.thrust_min_n >= prof.thrust_max_n:
        raise ConfigError(
            f"{path}: key 'thrust_min_n' = {prof.thrust_min_n}: not below thrust_max_n"
        )
    return prof


def load_payload_profile(path: Path) -> PayloadProfile:
    return _validate(PayloadProfile, read_toml(path), path)


def load_sensor_profile(path: Path):
    data = read_toml(path)
    kind = data.get("kind")
    if kind not in SENSOR_KINDS:
        raise ConfigError(
            f"{path}: key 'kind' = {kind!r}: expected one of {', '.join(SENSOR_KINDS)}"
        )
    return _validate(SENSOR_KINDS[kind], data, path)


def parse_overrides(items) -> dict[str, Any]:
    """`--set KEY=VALUE` items: KEY dotted (world.control_rate_hz), VALUE a TOML value
    (400, "ground", [1, 2]) or else a bare string."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, KEY like world.mode")
        out[key] = _toml_or_text(text)
    return out


def _toml_or_text(text: str) -> Any:
    """A command line's VALUE: a TOML value (400, "ground", [1, 2]), or else the bare string."""
    try:
        return tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def parse_faults(items) -> list[dict[str, Any]]:
    """`--fault KIND:KEY=VALUE,...` items as [[faults]] tables (values TOML, as --set's)."""
    out = []
    for item in items or ():
        kind, _, rest = item.partition(":")
        fault: dict[str, Any] = {"kind": kind.strip()}
        for part in filter(None, (x.strip() for x in rest.split(","))):
            key, sep, text = part.partition("=")
            if not sep or not key.strip():
                raise ConfigError(
                    f"--fault {item!r}: expected KIND:KEY=VALUE,..., e.g. "
                    "link_down:uav=2,at_s=5,duration_s=3"
                )
            fault[key.strip()] = _toml_or_text(text)
        out.append(fault)
    return out


INSTANCES = 8  # `--instance K`, K in 0..7: every port block below stays apart from the others
INSTANCE_SLOTS = 20  # UAVs per instance (MAVLink and SITL ports: PORT_STRIDE apart per UAV)
# consecutive UAVs' ports are this far apart, as ArduPilot SITL's -I moves an instance's
PORT_STRIDE = 10


def uav_port(base: int, uav: int, slots_before: int = 0) -> int:
    """UAV I's port (I from 1) in the block of ports that starts at `base`, the block moved
    by `slots_before` UAV slots (a SITL instance -I{slots_before + I - 1}, an instance's
    share): every port of the project that is 10 apart per UAV is this one function (PX4's,
    one apart per instance, are its backend's)."""
    return base + PORT_STRIDE * (slots_before + uav - 1)


def instance_overrides(cfg: Config, k: int) -> dict[str, Any]:
    """The overrides that make run (or sitl) instance K share a machine with instances
    0..7 of the same scenario, as sim_vehicle.py's -I does: the Zenoh endpoint's port + K,
    the built-in autopilots' MAVLink ports moved by 20 K UAV slots, and each backend's own
    ports as it says (Backend.instance_overrides)."""
    if not 0 <= k < INSTANCES:
        raise ConfigError(f"--instance {k}: expected 0..{INSTANCES - 1}")
    if cfg.n_uavs > INSTANCE_SLOTS:
        raise ConfigError(
            f"--instance {k}: {cfg.path} has {cfg.n_uavs} UAVs, an instance has room for "
            f"{INSTANCE_SLOTS}; set bus.world_endpoint and autopilot.tcp_base_port instead"
        )
    if k == 0:
        return {}
    sc = cfg.scenario
    proto, _, addr = sc.bus.world_endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if not port.isdigit():
        raise ConfigError(
            f"--instance {k}: bus.world_endpoint = {sc.bus.world_endpoint!r} has no port"
        )
    over: dict[str, Any] = {
        "bus.world_endpoint": f"{proto}/{host}:{int(port) + k}",
        "bus.run": f"{sc.bus.run}-i{k}",
    }
    from . import backends

    for b in backends.registered().values():
        over |= b.instance_overrides(cfg, k, INSTANCE_SLOTS)
    if sc.autopilot.tcp_base_port:
        over["autopilot.tcp_base_port"] = uav_port(
            sc.autopilot.tcp_base_port, 1, INSTANCE_SLOTS * k
        )
    return over


def set_args(overrides: dict[str, Any]) -> list[str]:
    """parse_overrides' inverse: `--set KEY=VALUE` arguments for a child process (a JSON
    scalar or list is a TOML value, so the child validates the same configuration; a table,
    which JSON would not write as TOML, goes as one dotted key per value)."""

    def flat(key: str, value) -> list[tuple[str, Any]]:
        if isinstance(value, dict):
            return [kv for k, v in value.items() for kv in flat(f"{key}.{k}", v)]
        return [(key, value)]

    pairs = [kv for key, value in overrides.items() for kv in flat(key, value)]
    return [x for key, value in pairs for x in ("--set", f"{key}={toml_value(value)}")]


def toml_value(value) -> str:
    """A TOML value for JSON data: JSON's scalars and arrays are TOML already; a table
    (inside an array: `faults`) is written inline, its keys quoted."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return json.dumps(value)


def _apply_overrides(data: dict, overrides: dict[str, Any], path: Path) -> None:
    for key, value in overrides.items():
        *parents, last = key.split(".")
        node = data
        for i, part in enumerate(parents):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(
                    f"{path}: --set {key}: '{'.'.join(parents[: i + 1])}' is not a table"
                )
        node[last] = value


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> Config:
    """The scenario file at `path`, with `overrides` (dotted keys, see parse_overrides)
    applied before validation, so that an override is checked like the file's own keys."""
    path = Path(path)
    data = read_toml(path)
    _apply_overrides(data, overrides or {}, path)
    sc: Scenario = _validate(scenario_model(), data, path)
    n = sc.uav.count
    has_payload = sc.payload.profile != "none"
    for section in ("tethers", "formation", "trajectory"):
        if has_payload and getattr(sc, section) is None:
            raise ConfigError(
                f"{path}: missing key '{section}' (needed with a payload; "
                'payload.profile = "none" flies UAVs alone)'
            )
        if not has_payload and getattr(sc, section) is not None:
            raise ConfigError(
                f"{path}: key '{section}': no payload (payload.profile = "
                '"none"), so no tethers, formation or payload trajectory'
            )
    # every problem at once, not one per run: each check adds what it finds
    problems: list[str] = []
    if has_payload:
        _check_formation(sc, path, n, problems)
    if sc.uav_trajectories is not None and len(sc.uav_trajectories) != n:
        problems.append(
            f"{path}: key 'uav_trajectories': {len(sc.uav_trajectories)} "
            f"trajectories, uav.count is {n}"
        )
    for i, incl in enumerate(sc.analysis.inclinations_deg):
        if incl >= 90.0:
            problems.append(
                f"{path}: key 'analysis.inclinations_deg[{i}]' = {incl}: must be below 90°"
            )
    for i, incl in enumerate(sc.analysis.planar_inclinations_deg):
        if abs(incl) >= 90.0:
            problems.append(
                f"{path}: key 'analysis.planar_inclinations_deg[{i}]' = {incl}: "
                "must be within (-90°, 90°)"
            )
    if math.hypot(*sc.analysis.accel_direction) == 0.0:
        problems.append(f"{path}: key 'analysis.accel_direction' = [0, 0, 0]: not a direction")
    _check_world(sc, path, problems)
    _check_mission(sc, path, problems)
    _check_faults(sc, path, problems)
    if problems:
        raise ConfigError("\n".join(problems))
    uav = load_uav_profile(_profile_path(sc.uav.profile, "uav", path, "uav.profile"))
    payload = (
        None
        if not has_payload
        else load_payload_profile(
            _profile_path(sc.payload.profile, "payload", path, "payload.profile")
        )
    )
    if sc.payload.mass_kg is not None:
        if payload is None:
            raise ConfigError(
                f"{path}: key 'payload.mass_kg' = {sc.payload.mass_kg}: payload.profile is "
                "'none' (no payload to weigh)"
            )
        payload = payload.model_copy(update={"mass_kg": sc.payload.mass_kg})

    def sensor(ref, key, kinds, rate_set=False):
        prof = load_sensor_profile(_profile_path(ref, "sensor", path, key))
        if prof.kind not in kinds:
            raise ConfigError(
                f"{path}: key '{key}' = {ref!r}: a {prof.kind} sensor, "
                f"expected {' or '.join(kinds)}"
            )
        if not rate_set and prof.rate_hz > sc.world.physics_rate_hz:
            raise ConfigError(
                f"{path}: key '{key}' = {ref!r}: rate {prof.rate_hz} Hz above "
                f"world.physics_rate_hz {sc.world.physics_rate_hz}"
            )
        return prof

    ss = sc.sensors
    imu = (  # the profile's rate is checked unless imu_rate_hz replaces it
        None
        if ss.imu is None
        else sensor(ss.imu, "sensors.imu", ("imu",), rate_set=ss.imu_rate_hz is not None)
    )
    if imu is not None and ss.imu_rate_hz is not None:
        if ss.imu_rate_hz > sc.world.physics_rate_hz:
            raise ConfigError(
                f"{path}: key 'sensors.imu_rate_hz' = {ss.imu_rate_hz}: above "
                f"world.physics_rate_hz {sc.world.physics_rate_hz}"
            )
        imu = imu.model_copy(update={"rate_hz": ss.imu_rate_hz})
    pos = tuple(
        sensor(r, f"sensors.position[{k}]", ("optitrack", "rtk", "gps"))
        for k, r in enumerate(ss.position)
    )
    pay = (
        tuple(sensor(r, f"sensors.payload[{k}]", ("uwb",)) for k, r in enumerate(ss.payload))
        if has_payload
        else ()
    )
    kinds = [p.kind for p in pos]
    if len(set(kinds)) != len(kinds):
        raise ConfigError(
            f"{path}: key 'sensors.position' = {list(ss.position)!r}: two sensors of one kind"
        )
    for k, f in enumerate(sc.faults):
        if f.kind == "sensor_outage" and f.sensor not in kinds:
            raise ConfigError(
                f"{path}: key 'faults[{k}].sensor' = {f.sensor!r}: the scenario's position "
                f"sensors are {kinds}"
            )
    return Config(path, sc, uav, payload, imu, pos, pay, dict(overrides or {}))


def _check_mission(sc: Scenario, path: Path, problems: list[str]) -> None:
    rate, agent = sc.world.physics_rate_hz, sc.agent.rate_hz
    if rate % agent:
        problems.append(
            f"{path}: key 'agent.rate_hz' = {agent}: must divide world.physics_rate_hz {rate}"
        )
    if sc.report.settle_s >= sc.mission.track_s:
        problems.append(
            f"{path}: key 'report.settle_s' = {sc.report.settle_s}: leaves no steady-state "
            f"window in mission.track_s = {sc.mission.track_s}"
        )


def _check_faults(sc: Scenario, path: Path, problems: list[str]) -> None:
    killed: set[int] = set()
    for k, f in enumerate(sc.faults):
        key = f"{path}: key 'faults[{k}]"
        if f.uav > sc.uav.count:
            problems.append(f"{key}.uav' = {f.uav}: the scenario has UAVs 1..{sc.uav.count}")
        timed = f.kind in TIMED_FAULTS
        if timed and f.duration_s is None:
            problems.append(f"{key}.duration_s': missing (a {f.kind} lasts a stated time)")
        if not timed and f.duration_s is not None:
            problems.append(
                f"{key}.duration_s' = {f.duration_s}: a {f.kind} is for good (no duration)"
            )
        if f.kind == "link_burst" and f.loss == 0 and f.delay_s == 0:
            problems.append(f"{key}': a link_burst needs a loss or a delay_s above 0")
        if f.kind != "link_burst" and (f.loss or f.delay_s):
            problems.append(f"{key}': loss and delay_s are a link_burst's, not a {f.kind}'s")
        if (f.kind == "sensor_outage") != (f.sensor is not None):
            problems.append(
                f"{key}.sensor': a sensor_outage names its sensor, and nothing else does"
            )
        if f.kind == "tether_break" and sc.tethers is None:
            problems.append(f"{key}.kind' = 'tether_break': the scenario has no tethers")
        if f.kind == "agent_kill":
            if f.uav in killed:
                problems.append(f"{key}.uav' = {f.uav}: that agent is killed twice")
            killed.add(f.uav)
        if f.at_s >= sc.mission.track_s:
            problems.append(
                f"{key}.at_s' = {f.at_s}: after the tracking (mission.track_s = "
                f"{sc.mission.track_s}): it would never happen"
            )


def check_mission_fits_plan(cfg: Config) -> None:
    """Tracking the payload plan must not outlast it (checked where a mission is flown)."""
    sc = cfg.scenario
    if sc.uav_trajectories is None and sc.trajectory is not None:
        if sc.mission.track_s > sc.plan.duration_s:
            raise ConfigError(
                f"{cfg.path}: key 'mission.track_s' = {sc.mission.track_s}: longer than the "
                f"payload plan (plan.duration_s = {sc.plan.duration_s})"
            )


def _check_formation(sc: Scenario, path: Path, n: int, problems: list[str]) -> None:
    for key, values in (
        ("tethers.length_m", sc.tethers.length_m),
        ("formation.inclination_deg", sc.formation.inclination_deg),
        ("formation.azimuth_deg", sc.formation.azimuth_deg),
    ):
        if len(values) != n:
            problems.append(
                f"{path}: key '{key}' = {values!r}: has {len(values)} entries, uav.count is {n}"
            )
    for i, incl in enumerate(sc.formation.inclination_deg):
        if incl >= 90.0:
            problems.append(
                f"{path}: key 'formation.inclination_deg[{i}]' = {incl}: a tether at or "
                "beyond 90° from the vertical cannot hold the payload up"
            )


def _check_bus(sc: Scenario, path: Path, problems: list[str]) -> None:
    bus = sc.bus
    if bus.certs_dir is None:
        return
    certs = (path.parent / bus.certs_dir).resolve()
    if not (certs / "ca.pem").is_file():
        problems.append(
            f"{path}: key 'bus.certs_dir' = {bus.certs_dir!r}: no {certs / 'ca.pem'} "
            f"(make the certificates with: tetherlab certs {certs} --uavs N)"
        )
    for name in ("world_endpoint", "router"):
        ep = getattr(bus, name)
        if ep is not None and not ep.startswith("tls/"):
            problems.append(
                f"{path}: key 'bus.{name}' = {ep!r}: a secured bus (bus.certs_dir) takes "
                "tls/HOST:PORT endpoints"
            )


def _check_autopilot(sc: Scenario, path: Path, problems: list[str]) -> None:
    # [autopilot] params are checked against the autopilot's own table where an autopilot
    # is built or a run starts (autopilot.params.scenario_params): this layer knows no
    # autopilot.
    ap = sc.autopilot
    key = ap.signing_key_hex
    if key is not None:
        try:
            ok = len(bytes.fromhex(key)) == 32
        except ValueError:
            ok = False
        if not ok:
            problems.append(
                f"{path}: key 'autopilot.signing_key_hex' = {key!r}: expected "
                "64 hexadecimal digits (a 32-byte key)"
            )
    for k, ep in enumerate(ap.udp_out):
        host, _, port = ep.rpartition(":")
        if not host or not port.isdigit():
            problems.append(f"{path}: key 'autopilot.udp_out[{k}]' = {ep!r}: expected HOST:PORT")


def _check_world(sc: Scenario, path: Path, problems: list[str]) -> None:
    _check_bus(sc, path, problems)
    _check_autopilot(sc, path, problems)
    w = sc.world
    if w.physics_rate_hz % w.control_rate_hz:
        problems.append(
            f"{path}: key 'world.control_rate_hz' = {w.control_rate_hz}: must "
            f"divide world.physics_rate_hz = {w.physics_rate_hz}"
        )
    # The stiffest dynamics a step must resolve: ω dt ≤ 1 for the ground contact's spring
    # (ω = 2π contact_frequency_hz) and the tethers' Baumgarte terms. Measured with the
    # 30 Hz contact: a landed UAV was thrown 40 m up at 20 Hz and 2.9 m at 50 Hz (RK4's
    # stability ends near ω dt = 2.8), exact from 100 Hz.
    stiff = [
        (w.baumgarte_alpha_per_s, "world.baumgarte_alpha_per_s"),
        (w.baumgarte_beta_per_s, "world.baumgarte_beta_per_s"),
    ]
    if w.ground.enabled:
        omega = 2 * math.pi * w.ground.contact_frequency_hz
        stiff.append((omega, "2π world.ground.contact_frequency_hz"))
    rate_needed, why = max(stiff)
    if w.physics_rate_hz < rate_needed:
        problems.append(
            f"{path}: key 'world.physics_rate_hz' = {w.physics_rate_hz}: below "
            f"{math.ceil(rate_needed)} Hz, one step per 1/ω of the stiffest dynamics ({why} "
            f"= {rate_needed:.4g} 1/s): the integration would be wrong or blow up"
        )
    if w.truth_rate_hz > w.physics_rate_hz:
        problems.append(
            f"{path}: key 'world.truth_rate_hz' = {w.truth_rate_hz}: above "
            f"world.physics_rate_hz = {w.physics_rate_hz}"
        )
    if w.scripted is not None:
        ids = w.scripted.uavs
        bad = [i for i in ids if i > sc.uav.count]
        if bad or len(set(ids)) != len(ids):
            problems.append(
                f"{path}: key 'world.scripted.uavs' = {ids!r}: ids must be "
                f"distinct, 1..{sc.uav.count}"
            )
    for k, f in enumerate(sc.forces):
        ok = f.body == "payload" or (
            f.body.startswith("uav")
            and f.body[3:].isdigit()
            and 1 <= int(f.body[3:]) <= sc.uav.count
        )
        if not ok:
            problems.append(
                f"{path}: key 'forces[{k}].body' = {f.body!r}: expected "
                f"'payload' or 'uav1'..'uav{sc.uav.count}'"
            )
