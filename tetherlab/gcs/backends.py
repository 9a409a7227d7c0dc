"""The run-side backend of each `--autopilot KIND`: what flies the UAVs in a rehearsal, what
it changes in the scenario, which children it starts, and what it tells the world, the
ground station and the agents. `rehearse` iterates these hooks and never asks which kind it
has; a new kind is a subclass here and an entry in BACKENDS (docs/gcs.md, "Autopilots").
"""

from __future__ import annotations

import os
from pathlib import Path

from ..ardupilot_params import ParamFileError, canonical, defaults_text, read_parm
from ..config import PROFILE_DIR, Config, ConfigError
from .launcher import Child, ProcessGroup

SITL_READY = "Waiting for connection"  # SITL's line once it listens on its SERIAL0 port
SITL_TLOG_PORT_OFFSET = 2  # the ground station records from SITL's SERIAL1
SITL_TCP_BASE_PORT = 5760  # SITL -I{I-1} serves SERIAL0 on 5760 + 10 (I - 1)
# What an ArduCopter flown elsewhere (mavlink:) must have for the agents' acceleration
# targets to track: checked by each agent, written with --write-params
GUIDED_PARAMS = PROFILE_DIR / "ardupilot" / "guided.parm"


class Backend:
    """The defaults: tetherlab's world simulates the vehicles, nothing else to start."""

    kind = ""
    simulated = True  # the world simulates these vehicles (else: no world at all)

    def describe(self) -> str:
        return self.kind

    def overrides(self, cfg: Config) -> dict:
        """Dotted-key overrides of the scenario (`cfg`, as the command line gave it) for this
        way of flying."""
        return {}

    def world_args(self) -> list:
        return []

    def start(self, group: ProcessGroup, cfg: Config, cfg_args, links, out, lockstep) -> dict:
        """Start the autopilots, wait until each is ready; {name: Child}."""
        return {}

    def gcs_args(self) -> list:
        return []

    def agent_args(self, uav: int, out: Path) -> list:
        return []

    def stepping(self, group: ProcessGroup, children: dict[str, Child]) -> None:
        """Called once the world steps (every process is up)."""


class Builtin(Backend):
    """tetherlab's own autopilots, stepped inside the world's process (autopilot/host.py):
    each its own MAVLink endpoint, gated on its agent in lockstep; nothing else to start."""

    kind = "builtin"

    def world_args(self) -> list:
        return ["--driver", "hosted:all", "--gate-agents"]


class Ardupilot(Backend):
    """One ArduCopter SITL per UAV, physics through the world's JSON bridge."""

    kind = "ardupilot"

    def __init__(self, binary: Path):
        self.binary = binary
        self.tlog_urls: list[str] = []  # each SITL's SERIAL1 (overrides)

    def describe(self) -> str:
        return f"{self.kind}:{self.binary}"

    def overrides(self, cfg: Config) -> dict:
        # ArduCopter starts on the ground, boots and arms on sim time, and wants frames at
        # its loop rate or above (config.ArdupilotSection)
        sc = cfg.scenario
        ap = sc.ardupilot
        serial0 = SITL_TCP_BASE_PORT + 10 * ap.instance_base
        # the ground station records SERIAL1 (SERIAL0 takes one client, the agent)
        self.tlog_urls = [
            sc.agent.mavlink_url.format(port=serial0 + 10 * k + SITL_TLOG_PORT_OFFSET)
            for k in range(cfg.n_uavs)
        ]
        return {
            "world.physics_rate_hz": ap.physics_rate_hz,
            "world.control_rate_hz": ap.control_rate_hz,
            "initial.kind": "ground",
            "mission.track_at_s": sc.mission.track_at_s + ap.arming_allowance_s,
            "agent.arm_timeout_s": max(sc.agent.arm_timeout_s, ap.arming_allowance_s),
            "agent.autopilot_lag_s": ap.autopilot_lag_s,
            # where SITL -I{instance_base} serves SERIAL0
            "autopilot.tcp_base_port": serial0,
        }

    def world_args(self) -> list:
        # the world records a sample of the exchange in its record directory
        return ["--driver", "ardupilot:all", "--gate-agents"]

    def start(self, group, cfg, cfg_args, links, out, lockstep) -> dict:
        children = {}
        for i in range(1, cfg.n_uavs + 1):
            cwd = out / f"ardupilot{i}"
            cwd.mkdir(exist_ok=True)
            children[f"ardupilot{i}"] = group.start(
                f"ardupilot{i}", sitl_argv(cfg, self.binary, i, cwd), cwd=cwd, control=False
            )
        for c in children.values():
            group.wait_ready(c, marker=SITL_READY)
        return children

    def gcs_args(self) -> list:
        return tlog_args(self.tlog_urls)

    def agent_args(self, uav, out) -> list:
        return ["--sim-time-waits", "--params", out / f"ardupilot{uav}" / "defaults.parm"]

    def stepping(self, group, children) -> None:
        for name, c in children.items():  # SITL's boot lines end with its first client
            if name.startswith("ardupilot"):
                group.mark_started(c)


class Mavlink(Backend):
    """Autopilots already running elsewhere (real vehicles, SITL started by hand): no world,
    no autopilot of ours; the agents fly by the vehicles' own position estimates."""

    kind = "mavlink"
    simulated = False

    def __init__(self, urls: tuple[str, ...], write_params: bool):
        self.urls, self.write_params = urls, write_params

    def overrides(self, cfg: Config) -> dict:
        sc = cfg.scenario
        return {
            "agent.position_source": "mavlink",  # no world: the vehicles' own estimates
            "world.mode": "realtime",
            # a vehicle's first position comes once its EKF has an origin (a SITL boots
            # when its first client connects: about 40 s here)
            "agent.position_timeout_s": max(sc.agent.position_timeout_s, 120.0),
        }

    def gcs_args(self) -> list:
        # a vehicle's link is the agent's; with no world the station is the rendezvous
        return ["--no-tlog", "--listen"]

    def agent_args(self, uav, out) -> list:
        args = ["--mavlink", self.urls[uav - 1], "--params", GUIDED_PARAMS]
        return args + (["--write-params"] if self.write_params else [])


class Px4(Backend):
    """One PX4 SITL per UAV, physics through the world's simulator link (drivers/px4.py)."""

    kind = "px4"

    def __init__(self, build: Path):
        self.build = build  # PX4's build directory: bin/px4 and etc/
        self.instance_base = 0  # the scenario's [px4] instance_base (overrides)
        self.n_uavs = 0

    def describe(self) -> str:
        return f"{self.kind}:{self.build}"

    def overrides(self, cfg: Config) -> dict:
        sc = cfg.scenario
        px = sc.px4
        self.instance_base, self.n_uavs = px.instance_base, sc.uav.count
        if px.instance_base + sc.uav.count > PX4_INSTANCES:
            raise ConfigError(
                f"px4.instance_base = {px.instance_base} with {sc.uav.count} UAVs: PX4 "
                f"instances {px.instance_base}..{px.instance_base + sc.uav.count - 1}, but PX4 "
                f"moves its offboard MAVLink port only for instances 0..{PX4_INSTANCES - 1} "
                "(above, all share udp 14549)"
            )
        o = {
            "world.physics_rate_hz": px.physics_rate_hz,
            "world.control_rate_hz": px.control_rate_hz,
            "sensors.imu_rate_hz": px.control_rate_hz,  # one HIL_SENSOR per frame
            "initial.kind": "ground",
            "mission.track_at_s": sc.mission.track_at_s + px.arming_allowance_s,
            "agent.arm_timeout_s": max(sc.agent.arm_timeout_s, px.arming_allowance_s),
            "agent.autopilot_lag_s": px.autopilot_lag_s,
        }
        # PX4's EKF wants a GNSS receiver: motion capture alone (the agents still fly by
        # it) gets the [px4] gnss_profile's as well
        if not {p.kind for p in cfg.position_sensors} & {"rtk", "gps"}:
            o["sensors.position"] = [*sc.sensors.position, px.gnss_profile]
        return o

    def world_args(self) -> list:
        # the world records a sample of the exchange in its record directory
        return ["--driver", "px4:all", "--gate-agents"]

    def start(self, group, cfg, cfg_args, links, out, lockstep) -> dict:
        children = {}
        px = cfg.scenario.px4
        for i in range(1, cfg.n_uavs + 1):
            cwd = out / f"px4{i}"
            root = px4_rootfs(cfg, self.build, i, cwd)
            env = {"PX4_SIM_MODEL": PX4_MODEL}
            if not lockstep:
                env["PX4_SIM_SPEED_FACTOR"] = "1"
            argv = [str(self.build / "bin" / "px4"), "-i", str(px.instance_base + i - 1), "-d"]
            children[f"px4_{i}"] = group.start(
                f"px4_{i}", [*argv, "-w", str(cwd), str(root)], cwd=cwd, control=False, env=env
            )
        for c in children.values():
            group.wait_ready(c, marker=PX4_READY)
        return children

    def gcs_args(self) -> list:
        # each PX4's ground-station link (udp 18570 + k): it answers the station it hears
        k0 = self.instance_base
        return tlog_args(f"udpout:127.0.0.1:{PX4_GCS_PORT + k0 + i}" for i in range(self.n_uavs))

    def agent_args(self, uav, out) -> list:
        return ["--sim-time-waits", "--mavlink", f"udpin:127.0.0.1:{self._offboard_port(uav)}"]

    def _offboard_port(self, uav: int) -> int:
        return PX4_OFFBOARD_PORT + self.instance_base + uav - 1


PX4_MODEL = "tetherlab"  # PX4_SIM_MODEL: the airframe px4_rootfs writes (22000_tetherlab)
PX4_AIRFRAME_ID = 22000
PX4_BASE_AIRFRAME = "10016_none_iris"  # PX4's quad-X for an external simulator
PX4_READY = "Waiting for simulator"  # PX4's line once its simulator module connects out
PX4_OFFBOARD_PORT = 14540  # PX4 -i k sends its onboard MAVLink link to udp 14540 + k
PX4_GCS_PORT = 18570  # PX4 -i k serves its ground-station link on udp 18570 + k
PX4_INSTANCES = 10  # ... for k < 10 (px4-rc.mavlink: every k above 9 sends to 14549)
PX4_PARAMS = PROFILE_DIR / "px4"


def read_px4_params(path: Path) -> dict[str, float]:
    """NAME VALUE lines (# comments), or ConfigError naming the file and line."""
    out = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split()
        try:
            if len(parts) != 2:
                raise ValueError
            out[parts[0]] = float(parts[1])
        except ValueError:
            raise ConfigError(f"{path}:{n}: expected NAME VALUE, got {line.strip()!r}") from None
    return out


def px4_params(cfg: Config, uav: int) -> dict[str, float]:
    """What UAV I's PX4 runs with: its system id, the UAV profile's airframe (rotor
    positions in PX4's FRD body frame and motor order, thrust and yaw-moment coefficients,
    hover thrust), common.params, the profile's <name>.params if shipped, [px4] params."""
    u = cfg.uav
    l_phi, l_theta = u.arm_length_m
    # world/physics.py's quad-X (FLU): motor 1 front right, 2 rear left, 3 front left, 4
    # rear right; 1 and 2 turn CCW (PX4: KM > 0)
    pos_frd = [(l_theta, l_phi), (-l_theta, -l_phi), (l_theta, -l_phi), (-l_theta, l_phi)]
    km = [u.rotor_yaw_torque_m, u.rotor_yaw_torque_m, -u.rotor_yaw_torque_m, -u.rotor_yaw_torque_m]
    p: dict[str, float] = {"MAV_SYS_ID": float(uav), "CA_ROTOR_COUNT": 4.0}
    for k, ((px, py), m) in enumerate(zip(pos_frd, km, strict=True)):
        p |= {
            f"CA_ROTOR{k}_PX": px,
            f"CA_ROTOR{k}_PY": py,
            f"CA_ROTOR{k}_CT": u.thrust_max_n / 4.0,
            f"CA_ROTOR{k}_KM": m,
        }
    # the UAV's own weight: PX4's hover-thrust estimator learns the tethers' share
    p["MPC_THR_HOVER"] = round(min(0.8, max(0.1, u.hover_thrust_n / u.thrust_max_n)), 3)
    p |= read_px4_params(PX4_PARAMS / "common.params")
    own = PX4_PARAMS / f"{u.name}.params"
    if own.is_file():
        p |= read_px4_params(own)
    return p | {k: float(v) for k, v in cfg.scenario.px4.params.items()}


def px4_rootfs(cfg: Config, build: Path, uav: int, cwd: Path) -> Path:
    """UAV I's PX4 working directory: `etc` a tree of links into the build's etc with one
    file more, the run's airframe (PX4 takes an `etc` directory it finds as it is)."""
    etc = cwd / "etc"
    src = build / "etc"
    for d, _dirs, files in os.walk(src):
        rel = Path(d).relative_to(src)
        (etc / rel).mkdir(parents=True, exist_ok=True)
        for f in files:
            link = etc / rel / f
            if not link.exists():
                link.symlink_to(Path(d) / f)
    lines = [
        "#!/bin/sh",
        f"# @name tetherlab {cfg.uav.name} (UAV {uav}), generated by the run",
        f". ${{R}}etc/init.d-posix/airframes/{PX4_BASE_AIRFRAME}",
    ]
    lines += [f"param set {k} {v:g}" for k, v in px4_params(cfg, uav).items()]
    air = etc / "init.d-posix" / "airframes" / f"{PX4_AIRFRAME_ID}_{PX4_MODEL}"
    air.write_text("\n".join(lines) + "\n")
    return etc


def tlog_args(urls) -> list:
    """The ground station's `--tlog-url` for each vehicle, in UAV order."""
    return [x for url in urls for x in ("--tlog-url", url)]


def ardupilot_param_file(cfg: Config) -> Path:
    """The ArduCopter parameter file for the UAV profile (or [ardupilot] param_file)."""
    ap = cfg.scenario.ardupilot
    if ap.param_file:
        path = (cfg.path.parent / ap.param_file).resolve()
    else:
        path = PROFILE_DIR / "ardupilot" / f"{cfg.uav.name}.parm"
    if not path.is_file():
        raise ConfigError(
            f"{cfg.path}: no ArduCopter parameter file {path} for UAV profile "
            f"{cfg.uav.name!r} (set ardupilot.param_file)"
        )
    return path


def ardupilot_params(cfg: Config) -> dict[str, float]:
    """What UAV I's ArduCopter must run with: SITL's frame rate (SIM_RATE_HZ, the world's
    control rate), the profile's parameter file (or [ardupilot] param_file), then
    [ardupilot] params, by today's names (tetherlab/ardupilot_params.py)."""
    path = ardupilot_param_file(cfg)
    try:
        params = read_parm(path)
    except ParamFileError as err:
        raise ConfigError(str(err)) from None
    ap = cfg.scenario.ardupilot
    own = {canonical(k): float(v) for k, v in ap.params.items()}
    rate = own.get("SIM_RATE_HZ", params.get("SIM_RATE_HZ", ap.control_rate_hz))
    if rate != ap.control_rate_hz:
        raise ConfigError(
            f"{cfg.path}: SIM_RATE_HZ = {rate:g} but ardupilot.control_rate_hz = "
            f"{ap.control_rate_hz}: SITL's frame rate is the world's control rate (set "
            "ardupilot.control_rate_hz instead)"
        )
    return {"SIM_RATE_HZ": float(ap.control_rate_hz), **params, **own}


def sitl_argv(cfg: Config, binary: Path, uav: int, run_dir: Path) -> list[str]:
    """ArduCopter SITL for UAV I: instance -I{b+I-1} (b = [ardupilot] instance_base), JSON
    physics on 9002 + 10 (b + I - 1), the shared --home (the ground below the world's
    origin), --sysid I (every version takes it; the parameter was renamed), and a wiped
    eeprom loaded with `ardupilot<I>/defaults.parm`: the run's parameters under every name
    each has had, so that old and new builds alike take them; the agent checks after boot
    that each has its value (docs/agents.md)."""
    sc = cfg.scenario
    a = sc.autopilot
    defaults = run_dir / "defaults.parm"
    defaults.write_text(defaults_text(ardupilot_params(cfg)))
    home = f"{a.origin_lat_deg},{a.origin_lon_deg},{a.origin_alt_m + sc.world.ground.height_m},0"
    speedup = sc.ardupilot.speedup if sc.world.mode == "lockstep" else sc.world.speedup
    return [
        str(binary),
        "--model",
        "JSON:127.0.0.1",
        "-I",
        str(sc.ardupilot.instance_base + uav - 1),
        "--sysid",
        str(uav),
        "--home",
        home,
        "--defaults",
        str(defaults),
        "--wipe",
        "--speedup",
        str(speedup),
    ]


def _builtin(rest: str, n_uavs: int, write_params: bool) -> Backend:
    return Builtin()


def _ardupilot(rest: str, n_uavs: int, write_params: bool) -> Backend:
    path = Path(rest).expanduser()
    if not rest or not path.is_file() or not os.access(path, os.X_OK):
        raise ConfigError(
            f"--autopilot ardupilot:{rest}: {path} is not an executable file (build ArduCopter "
            "SITL: ./waf configure --board sitl && ./waf copter, then give "
            "build/sitl/bin/arducopter)"
        )
    return Ardupilot(path.resolve())


def _px4(rest: str, n_uavs: int, write_params: bool) -> Backend:
    path = Path(rest).expanduser()
    build = path.parent.parent if path.name == "px4" and path.parent.name == "bin" else path
    if not (build / "bin" / "px4").is_file() or not (build / "etc").is_dir():
        raise ConfigError(
            f"--autopilot px4:{rest}: no bin/px4 and etc/ there (build PX4 SITL: make "
            "px4_sitl_default, then give build/px4_sitl_default or its bin/px4)"
        )
    return Px4(build.resolve())


def _mavlink(rest: str, n_uavs: int, write_params: bool) -> Backend:
    urls = tuple(u.strip() for u in rest.split(","))
    if not rest or len(urls) != n_uavs or not all(urls):
        raise ConfigError(
            f"--autopilot mavlink:{rest}: {len(urls)} URL(s) for the scenario's {n_uavs} "
            "UAV(s); give one per UAV, in UAV order"
        )
    return Mavlink(urls, write_params)


# --autopilot KIND[:ARGS] -> a parser of ARGS into its backend
BACKENDS = {"builtin": _builtin, "ardupilot": _ardupilot, "px4": _px4, "mavlink": _mavlink}


def parse_autopilot(spec: str | None, n_uavs: int, write_params: bool = False) -> Backend:
    """--autopilot builtin | ardupilot:PATH | px4:PATH | mavlink:URL,URL,..."""
    kind, _, rest = (spec or "builtin").partition(":")
    if write_params and kind != "mavlink":
        raise ConfigError("--write-params: only with --autopilot mavlink:URL,...")
    if kind not in BACKENDS or (kind != "builtin" and not rest):
        raise ConfigError(
            f"--autopilot {spec!r}: expected builtin, ardupilot:PATH, px4:PATH or "
            "mavlink:URL,URL,..."
        )
    return BACKENDS[kind](rest, n_uavs, write_params)
