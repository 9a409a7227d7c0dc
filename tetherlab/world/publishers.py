"""What the world puts on the bus, declared once its session is open (docs/bus.md, the keys):
its clock for observers, one tick per UAV (under the UAV's own key, so that agent I hears
its tick and its sensors on one subscriber, world/I/*, in the order they were published),
the truth, its events and status, the end of the run, and every sensor stream."""

from __future__ import annotations

from dataclasses import dataclass

from ..bus.keys import ended_key, world_key
from ..bus.session import declare_publisher


@dataclass
class WorldPublishers:
    clock: object
    ticks: list  # index UAV - 1
    truth: object
    events: object
    status: object
    ended: object
    sensors: dict  # (stream, UAV; 0 for the payload's UWB) -> publisher

    @classmethod
    def declare(cls, session, run: str, n_uavs: int, sensors) -> WorldPublishers:
        clock = declare_publisher(session, world_key(run, "clock"))
        ticks = [
            declare_publisher(session, world_key(run, "tick", i)) for i in range(1, n_uavs + 1)
        ]
        truth = declare_publisher(session, world_key(run, "truth"))
        events = declare_publisher(session, world_key(run, "events"))
        status = declare_publisher(session, world_key(run, "status"))
        ended = declare_publisher(session, ended_key(run))
        streams = {}
        for x in sensors:
            for i in [0] if x.stream == "uwb" else range(1, n_uavs + 1):
                streams[(x.stream, i)] = declare_publisher(session, world_key(run, x.stream, i))
        return cls(clock, ticks, truth, events, status, ended, streams)
