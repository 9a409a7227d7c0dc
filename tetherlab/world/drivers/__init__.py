"""World-side vehicle drivers: one per way a UAV's actuator commands reach the physics.

The world's own:
- `bus` (commands.py): tetherlab autopilot processes over Zenoh (every UAV not named);
- `scripted` (scripted.py): the world's own controller on truth ([world.scripted]).

And each backend's (tetherlab/backends/<kind>/driver.py, `Backend.driver()`): `hosted`
(the built-in autopilots stepped in the world's process), `ardupilot` (ArduCopter SITL
through its JSON physics backend), `px4` (PX4 SITL through its simulator interface),
`px4_hitl` (PX4 boards on serial links, the same interface), and any a registered plugin
brings.

The world loop calls each driver's hooks (base.py) and never asks which kind it has
(docs/world.md, "Vehicle drivers"; docs/backends.md, adding one).
"""

from __future__ import annotations

from ...scenario import ConfigError
from .base import Counters, Driver, WorldPort
from .commands import BusAutopilots
from .scripted import Scripted

DEFAULT = "bus"  # a UAV that no flag and no [world.scripted] names


class DriverAssignmentError(ValueError):
    """`world --driver KIND:UAVS` names a kind, or a UAV, it cannot have: str() says which."""


__all__ = [
    "DEFAULT",
    "Counters",
    "DriverAssignmentError",
    "Driver",
    "WorldPort",
    "assign",
    "choosable",
    "drivers",
]


def drivers() -> dict[str, type[Driver]]:
    """{kind: Driver class}: the world's own and every registered backend's."""
    from ... import backends

    out: dict[str, type[Driver]] = {d.kind: d for d in (BusAutopilots, Scripted)}
    for b in backends.registered().values():
        d = b.driver()
        if d is None or out.get(d.kind) is d:
            continue
        if d.kind in out:  # a plugin's driver that kept its base's kind would replace it
            raise ConfigError(
                f"backend {b.kind}: its driver {d.__name__} has the kind {d.kind!r} of "
                f"{out[d.kind].__name__} (give it a kind of its own)"
            )
        out[d.kind] = d
    return out


def choosable() -> list[str]:
    """The kinds `world --driver` names (scripted UAVs are the scenario's, [world.scripted])."""
    return [k for k in drivers() if k != "scripted"]


def assign(n: int, scripted: list[int], chosen: dict[str, list[int]]) -> dict[str, list[int]]:
    """{kind: UAVs} for every UAV 1..n: the scenario's scripted ones, then `chosen`
    (from `world --driver KIND:UAVS`), the rest by DEFAULT. A UAV named twice, or a
    scripted one named, is a DriverAssignmentError that says which."""
    owner = dict.fromkeys(scripted, "scripted")
    kinds = choosable()
    for kind, uavs in chosen.items():
        if kind not in kinds:
            raise DriverAssignmentError(f"--driver {kind}: not one of {', '.join(kinds)}")
        for u in uavs:
            if not 1 <= u <= n:
                raise DriverAssignmentError(
                    f"--driver {kind}: UAV {u} is not in the scenario's 1..{n}"
                )
            if u in owner:
                why = "scripted by [world.scripted]" if owner[u] == "scripted" else owner[u]
                raise DriverAssignmentError(f"--driver {kind}: UAV {u} is already {why}")
            owner[u] = kind
    out: dict[str, list[int]] = {}
    for u in range(1, n + 1):
        out.setdefault(owner.get(u, DEFAULT), []).append(u)
    return out
