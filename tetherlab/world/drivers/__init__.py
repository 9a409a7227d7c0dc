"""World-side vehicle drivers: one per way a UAV's actuator commands reach the physics.

- `bus` (commands.py): tetherlab autopilot processes over Zenoh (every UAV not named);
- `hosted` (hosted.py): tetherlab's autopilots stepped in the world's process;
- `ardupilot` (ardupilot.py): ArduCopter SITL through its JSON physics backend;
- `px4` (px4.py): PX4 SITL through its simulator interface (HIL_SENSOR / HIL_ACTUATOR_CONTROLS);
- `scripted` (scripted.py): the world's own controller on truth ([world.scripted]).

The world loop calls each driver's hooks (base.py) and never asks which kind it has. A new
way to fly is a module here with a `Driver` subclass and an entry in DRIVERS; the run-side
half (which processes to start) is its backend in gcs/backends.py (docs/world.md, "Vehicle
drivers").
"""

from __future__ import annotations

from .ardupilot import ArdupilotSitl
from .base import Counters, Driver, WorldPort
from .commands import BusAutopilots
from .hosted import HostedAutopilots
from .px4 import Px4Sitl
from .scripted import Scripted

DRIVERS: dict[str, type[Driver]] = {
    d.kind: d for d in (BusAutopilots, HostedAutopilots, ArdupilotSitl, Px4Sitl, Scripted)
}
DEFAULT = "bus"  # a UAV that no flag and no [world.scripted] names
# the kinds `world --driver` names (scripted UAVs are the scenario's, [world.scripted])
CHOOSABLE = [k for k in DRIVERS if k != "scripted"]

__all__ = ["DRIVERS", "DEFAULT", "CHOOSABLE", "Counters", "Driver", "WorldPort", "assign"]


def assign(n: int, scripted: list[int], chosen: dict[str, list[int]]) -> dict[str, list[int]]:
    """{kind: UAVs} for every UAV 1..n: the scenario's scripted ones, then `chosen`
    (from `world --driver KIND:UAVS`), the rest by DEFAULT. A UAV named twice, or a
    scripted one named, is a ValueError that says which."""
    owner = dict.fromkeys(scripted, "scripted")
    for kind, uavs in chosen.items():
        if kind not in CHOOSABLE:
            raise ValueError(f"--driver {kind}: not one of {', '.join(CHOOSABLE)}")
        for u in uavs:
            if not 1 <= u <= n:
                raise ValueError(f"--driver {kind}: UAV {u} is not in the scenario's 1..{n}")
            if u in owner:
                why = "scripted by [world.scripted]" if owner[u] == "scripted" else owner[u]
                raise ValueError(f"--driver {kind}: UAV {u} is already {why}")
            owner[u] = kind
    out: dict[str, list[int]] = {}
    for u in range(1, n + 1):
        out.setdefault(owner.get(u, DEFAULT), []).append(u)
    return out
