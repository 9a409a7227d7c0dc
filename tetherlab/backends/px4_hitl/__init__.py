"""PX4 boards in hardware-in-the-loop (`tetherlab run --realtime --autopilot
px4-hitl:DEVICE[@BAUD],...`): each UAV's flight controller on a serial link, in HITL mode,
flying the world's tethered physics through PX4's simulator messages (driver.py over
serial_link.py), the agents' MAVLink routed to the board over the same link. Realtime only;
each link's budget (budget.py) checked before anything starts. docs/hitl.md is the bench's
checklist."""

from __future__ import annotations

import os
import sys

from ...scenario import ConfigError
from ..base import AgentProfile, Backend, TimeMode
from ..px4 import px4_overrides, px4_params
from .budget import LinkBudget, hitl_budget
from .section import Px4HitlSection, parse_device

__all__ = ["Px4Hitl", "board_params", "link_budgets"]


# HIL outputs 1-4 are motors 1-4 (PX4's HIL Quadcopter X airframe, 1001_rc_quad_x.hil, sets
# these: without them a board in HIL mode sends no thrust)
HIL_MOTORS = {f"HIL_ACT_FUNC{k}": 100.0 + k for k in range(1, 5)}


def board_params(cfg, uav: int) -> dict[str, float]:
    """What UAV I's board must run with: PX4 SITL's airframe and parameters for the UAV
    profile (backends/px4/airframe.py), HIL mode (SYS_HITL = 1: sensors from HIL_SENSOR,
    outputs as HIL_ACTUATOR_CONTROLS) and the motors on the HIL outputs."""
    return px4_params(cfg, uav) | {"SYS_HITL": 1.0} | HIL_MOTORS


class Px4Hitl(Backend):
    kind = "px4_hitl"
    section = Px4HitlSection
    # never lockstep (overrides refuses it): the agents' time is the wall clock's, paced by
    # the world
    agent = AgentProfile(lockstep_time=TimeMode.REALTIME)
    args_usage = "DEVICE[@BAUD],..."
    takes_write_params = True

    def __init__(self, devices: list[str], write_params: bool = False):
        self.devices = devices
        self.write_params = write_params

    @classmethod
    def parse(cls, args, n_uavs, write_params):
        specs = [a.strip() for a in args.split(",")]
        if len(specs) != n_uavs or not all(specs):
            raise ConfigError(
                f"--autopilot px4-hitl:{args}: {len(specs)} device(s) for the scenario's "
                f"{n_uavs} UAV(s); give one per UAV, in UAV order (DEVICE[@BAUD])"
            )
        for spec in specs:
            try:
                dev, _ = parse_device(spec, 1)
            except ValueError as err:
                raise ConfigError(f"--autopilot px4-hitl: {err}") from None
            if not os.path.exists(dev):
                raise ConfigError(
                    f"--autopilot px4-hitl: {dev}: no such device (a board's USB port is "
                    "/dev/ttyACM<k>, a USB-serial adapter /dev/ttyUSB<k>)"
                )
        return cls(specs, write_params)

    @staticmethod
    def driver():
        from .driver import Px4Hitl as Px4HitlDriver

        return Px4HitlDriver

    def describe(self):
        return f"px4-hitl:{','.join(self.devices)}"

    def overrides(self, cfg):
        sc = cfg.scenario
        if sc.world.mode != "realtime":
            raise ConfigError(
                "--autopilot px4-hitl: a board runs on its own clock and cannot be stepped in "
                "lockstep; run with --realtime"
            )
        h = sc.px4_hitl
        if sc.px4.physics_rate_hz % h.sensor_rate_hz:
            raise ConfigError(
                f"px4_hitl.sensor_rate_hz = {h.sensor_rate_hz}: must divide px4.physics_rate_hz "
                f"= {sc.px4.physics_rate_hz} (one HIL_SENSOR a control frame)"
            )
        return px4_overrides(cfg, h.sensor_rate_hz) | {"px4_hitl.devices": list(self.devices)}

    def check(self, cfg):
        own = cfg.scenario.px4_hitl.agent_mavlink
        if own and len(own) != cfg.n_uavs:
            raise ConfigError(
                f"px4_hitl.agent_mavlink: {len(own)} URL(s) for the scenario's {cfg.n_uavs} "
                "UAV(s); give one per UAV, in UAV order, or none (the agents through the world)"
            )
        for u, budget in link_budgets(cfg).items():
            why = budget.refusal()
            if why:
                raise ConfigError(f"UAV {u}'s link ({self.devices[u - 1]}): {why}")

    def start(self, group, cfg, cfg_args, links, out, lockstep):
        # what the first minute prints: each board's link budget
        for u, budget in link_budgets(cfg).items():
            print(f"UAV {u} link budget: " + "; ".join(budget.lines()), file=sys.stderr)
        # what each board must run with, for its agent's parameter check: the airframe the
        # world simulates (as PX4 SITL's, airframe.py) and HIL mode
        for u in range(1, cfg.n_uavs + 1):
            lines = [f"# UAV {u}'s board, written by the run: checked by its agent"]
            lines += [f"{k} {v:g}" for k, v in board_params(cfg, u).items()]
            (out / f"board{u}.params").write_text("\n".join(lines) + "\n")
        return {}

    def agent_args(self, uav, out):
        args = ["--backend", self.kind, "--params", out / f"board{uav}.params"]
        return args + (["--write-params"] if self.write_params else [])

    def gcs_args(self):
        return ["--no-tlog"]  # the boards' MAVLink is routed by the world (gcs_port)

    @classmethod
    def mavlink_url(cls, cfg, uav):
        h = cfg.scenario.px4_hitl
        if h.agent_mavlink:  # a port of the board's own (a companion computer's)
            return h.agent_mavlink[uav - 1]
        # the world routes the board's MAVLink to udp agent_port_base + I - 1 (PX4's
        # offboard convention: the agent listens)
        return f"udpin:127.0.0.1:{h.agent_port_base + uav - 1}"


def link_budgets(cfg) -> dict[int, LinkBudget]:
    """Each UAV's link budget at the scenario's rates (the GNSS receiver's: PX4 gets one)."""
    sc = cfg.scenario
    h = sc.px4_hitl
    gnss = [p.rate_hz for p in cfg.position_sensors if p.kind in ("rtk", "gps")]
    out = {}
    for u, spec in enumerate(h.devices, start=1):
        _, baud = parse_device(spec, h.baud)
        out[u] = hitl_budget(
            baud=baud,
            usable_share=h.usable_share,
            sensor_rate_hz=h.sensor_rate_hz,
            gnss_rate_hz=max(gnss, default=0.0),
            actuator_rate_hz=h.actuator_rate_hz,
            agent_rate_hz=0.0 if h.agent_mavlink else sc.agent.rate_hz,  # on their own port
            board_stream_bytes_s=h.board_stream_bytes_s,
        )
    return out
