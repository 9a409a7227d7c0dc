"""What a backend is: one way of flying the UAVs (`tetherlab run --autopilot KIND[:ARGS]`).

A backend carries everything of its kind, and every process looks it up by its name
(`--backend KIND`) instead of being told by flags:

- its scenario section `[KIND]` (`section`, a pydantic model: the scenario's schema is
  assembled from the registered backends' sections, config.scenario_model);
- what it changes in the scenario (`overrides`) and where `--instance K` moves its ports
  (`instance_overrides`);
- its world driver (`driver()`: how its vehicles' actuator commands reach the physics,
  world/drivers/base.py), none when the world does not simulate its vehicles;
- which children a rehearsal starts for it and how it waits for them (`start`, `stepping`),
  and what the world, the ground station and the agents are given (`world_args`,
  `gcs_args`, `agent_args`);
- the agent's profile (`agent`): how the agent's time runs against its autopilot, and the
  autopilot's MAVLink address when the backend fixes it (`mavlink_url`).

The firmware an agent meets (ArduPilot or PX4 behaviour) is told by the autopilot's own
HEARTBEAT (mavlink/dialects.py), since one backend (the built-in, or a vehicle flown elsewhere) may
speak either. A new backend is a package beside these with a `Backend` subclass and one
`register` line (backends/__init__.py; docs/backends.md).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from ..runtime.launcher import Child, ProcessGroup
    from ..scenario import Config
    from ..world.drivers.base import Driver


class TimeMode(enum.Enum):
    """How an agent's time runs against its autopilot."""

    # lockstep; the autopilot answers no frame past the agent's release before it has
    # handled the MAVLink the agent's state counts (the built-in autopilot, gated)
    LOCKSTEP_GATED = "lockstep-gated"
    # lockstep; the autopilot answers only as sim time runs (a SITL, which the world gates on
    # the agent's release alone): every wait for it lets the world tick on
    LOCKSTEP_SIM_TIME = "lockstep-sim-time"
    # the world paces to the wall clock and waits for no agent: sim time runs while it waits
    REALTIME = "realtime"
    # no world: the vehicle's own time (a vehicle flown elsewhere)
    WALL_CLOCK = "wall-clock"

    @property
    def waits_in_sim_time(self) -> bool:
        """A wait for the autopilot lets the world's sim time run."""
        return self in (TimeMode.LOCKSTEP_SIM_TIME, TimeMode.REALTIME)

    @property
    def autopilot_counts_mavlink(self) -> bool:
        """The agent's state says how much MAVLink it sent; the autopilot waits for it."""
        return self is TimeMode.LOCKSTEP_GATED


@dataclass(frozen=True)
class AgentProfile:
    """What an agent needs to know of its backend."""

    # the agent's time mode in a lockstep world (a realtime world makes it REALTIME; a
    # backend without a world, or a position read from MAVLink, WALL_CLOCK)
    lockstep_time: TimeMode = TimeMode.LOCKSTEP_GATED

    def time_mode(self, world_mode: str, position_source: str) -> TimeMode:
        if self.lockstep_time is TimeMode.WALL_CLOCK or position_source == "mavlink":
            return TimeMode.WALL_CLOCK
        if world_mode == "realtime":
            return TimeMode.REALTIME
        return self.lockstep_time


class Backend:
    """The defaults: the world simulates the vehicles, nothing else to start."""

    kind: ClassVar[str] = ""
    simulated: ClassVar[bool] = True  # the world simulates these vehicles (else: no world)
    section: ClassVar[type | None] = None  # the scenario's [kind] section, a pydantic model
    agent: ClassVar[AgentProfile] = AgentProfile()
    # `--autopilot KIND:ARGS` says what ARGS are, for the usage line
    args_usage: ClassVar[str] = ""
    # `tetherlab run --write-params`: set the vehicles' parameters that differ
    takes_write_params: ClassVar[bool] = False

    @classmethod
    def parse(cls, args: str, n_uavs: int, write_params: bool) -> Backend:
        """The backend `--autopilot KIND:ARGS` names; a ConfigError says what is wrong."""
        return cls()

    @staticmethod
    def driver() -> type[Driver] | None:
        """The world's driver of these vehicles (imported when a world needs it)."""
        return None

    def describe(self) -> str:
        return self.kind

    def overrides(self, cfg: Config) -> dict[str, Any]:
        """Dotted-key overrides of the scenario (`cfg`, as the command line gave it) for this
        way of flying."""
        return {}

    def check(self, cfg: Config) -> None:
        """The resolved scenario (the overrides applied), before any process starts: a
        ConfigError refuses it, saying why."""

    @classmethod
    def instance_overrides(cls, cfg: Config, k: int, slots: int) -> dict[str, Any]:
        """Where `--instance K` moves this backend's ports (`slots` UAVs per instance)."""
        return {}

    def world_args(self) -> list:
        """The world flies every UAV with this backend's driver, gated on the agents."""
        return ["--backend", self.kind] if self.simulated else []

    def start(self, group: ProcessGroup, cfg: Config, cfg_args, links, out: Path, lockstep):
        """Start the autopilots, wait until each is ready; {name: Child}."""
        return {}

    def gcs_args(self) -> list:
        return []

    def agent_args(self, uav: int, out: Path) -> list:
        return ["--backend", self.kind]

    @classmethod
    def mavlink_url(cls, cfg: Config, uav: int) -> str | None:
        """UAV I's autopilot as the agent reaches it, when the backend fixes it (else the
        scenario's agent.mavlink_url)."""
        return None

    def stepping(self, group: ProcessGroup, children: dict[str, Child]) -> None:
        """Called once the world steps (every process is up)."""


def tlog_args(urls) -> list:
    """The ground station's `--tlog-url` for each vehicle, in UAV order."""
    return [x for url in urls for x in ("--tlog-url", url)]
