"""The Zenoh key space: tetherlab/<run>/<role>/<id>/<stream>.

role/id is the publisher: the world publishes what it measures of UAV i under world/<i>
(world/0 for what belongs to no UAV); autopilot i publishes its commands under autopilot/<i>.
"""

from __future__ import annotations

PREFIX = "tetherlab"

# stream -> message type name, for the docs and for tools that list the key space
STREAMS = {
    "clock": "Clock",
    "truth": "Truth",
    "uwb": "PayloadPosition",
    "events": "JSON",
    "status": "JSON",
    "imu": "Imu",
    "optitrack": "Pose",
    "rtk": "GnssFix",
    "gps": "GnssFix",
    "actuators": "ActuatorCommand",
}


def key(run: str, role: str, ident: int, stream: str) -> str:
    if stream not in STREAMS:
        raise ValueError(f"unknown stream {stream!r}")
    return f"{PREFIX}/{run}/{role}/{ident}/{stream}"


def world_key(run: str, stream: str, uav: int = 0) -> str:
    return key(run, "world", uav, stream)


def actuator_key(run: str, uav: int) -> str:
    return key(run, "autopilot", uav, "actuators")
