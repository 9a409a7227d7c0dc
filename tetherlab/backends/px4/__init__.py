"""The PX4 backend (`--autopilot px4:PATH`): one PX4 SITL per UAV, its physics through the
world's simulator link (driver.py, link.py, hil.py; the barometer it wants, barometer.py),
its airframe and parameters written by airframe.py."""

from __future__ import annotations

from pathlib import Path

from ...scenario import ConfigError
from ..base import AgentProfile, Backend, TimeMode, tlog_args
from .airframe import PX4_MODEL, px4_params, px4_rootfs
from .section import Px4Section

PX4_READY = "Waiting for simulator"  # PX4's line once its simulator module connects out
PX4_OFFBOARD_PORT = 14540  # PX4 -i k sends its onboard MAVLink link to udp 14540 + k
PX4_GCS_PORT = 18570  # PX4 -i k serves its ground-station link on udp 18570 + k
PX4_INSTANCES = 10  # ... for k < 10 (px4-rc.mavlink: every k above 9 sends to 14549)

__all__ = ["Px4", "px4_overrides", "px4_params", "px4_rootfs"]


def px4_overrides(cfg, sensor_rate_hz: int) -> dict:
    """What flying PX4 through its simulator interface changes in the scenario (SITL, or a
    board in HITL): one HIL_SENSOR a frame at `sensor_rate_hz`, a ground start with time to
    boot and arm, PX4's lag for the agents' ESO, and a GNSS receiver for PX4's EKF."""
    sc = cfg.scenario
    px = sc.px4
    o = {
        "world.physics_rate_hz": px.physics_rate_hz,
        "world.control_rate_hz": sensor_rate_hz,
        "sensors.imu_rate_hz": sensor_rate_hz,  # one HIL_SENSOR per frame
        "initial.kind": "ground",
        "mission.track_at_s": sc.mission.track_at_s + px.arming_allowance_s,
        "agent.arm_timeout_s": max(sc.agent.arm_timeout_s, px.arming_allowance_s),
        "agent.autopilot_lag_s": px.autopilot_lag_s,
    }
    # PX4's EKF wants a GNSS receiver: motion capture alone (the agents still fly by it)
    # gets the [px4] gnss_profile's as well
    if not {p.kind for p in cfg.position_sensors} & {"rtk", "gps"}:
        o["sensors.position"] = [*sc.sensors.position, px.gnss_profile]
    return o


class Px4(Backend):
    kind = "px4"
    section = Px4Section
    # PX4 is not gated on the agent: it answers as sim time runs
    agent = AgentProfile(lockstep_time=TimeMode.LOCKSTEP_SIM_TIME)
    args_usage = "PATH"

    def __init__(self, build: Path):
        self.build = build  # PX4's build directory: bin/px4 and etc/
        self.instance_base = 0  # the scenario's [px4] instance_base (overrides)
        self.n_uavs = 0

    @classmethod
    def parse(cls, args, n_uavs, write_params):
        path = Path(args).expanduser()
        build = path.parent.parent if path.name == "px4" and path.parent.name == "bin" else path
        if not (build / "bin" / "px4").is_file() or not (build / "etc").is_dir():
            raise ConfigError(
                f"--autopilot px4:{args}: no bin/px4 and etc/ there (build PX4 SITL: make "
                "px4_sitl_default, then give build/px4_sitl_default or its bin/px4)"
            )
        return cls(build.resolve())

    @staticmethod
    def driver():
        from .driver import Px4Sitl

        return Px4Sitl

    def describe(self):
        return f"{self.kind}:{self.build}"

    def overrides(self, cfg):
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
        return px4_overrides(cfg, px.control_rate_hz)

    @classmethod
    def instance_overrides(cls, cfg, k, slots):
        # PX4's own ports stop moving with its instance above 9 (PX4_INSTANCES): its
        # instances move by the UAV count, not by whole slots
        return {"px4.instance_base": cfg.scenario.px4.instance_base + cfg.n_uavs * k}

    def start(self, group, cfg, cfg_args, links, out, lockstep):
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

    def gcs_args(self):
        # each PX4's ground-station link (udp 18570 + k): it answers the station it hears
        k0 = self.instance_base
        return tlog_args(f"udpout:127.0.0.1:{PX4_GCS_PORT + k0 + i}" for i in range(self.n_uavs))

    @classmethod
    def mavlink_url(cls, cfg, uav):
        # PX4 -i k sends its onboard link to udp 14540 + k
        return f"udpin:127.0.0.1:{PX4_OFFBOARD_PORT + cfg.scenario.px4.instance_base + uav - 1}"
