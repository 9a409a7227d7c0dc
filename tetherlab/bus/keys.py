"""The Zenoh key space: tetherlab/<run>/<role>/<id>/<stream>.

role/id is the publisher: the world publishes what it measures of UAV i under world/<i>
(world/0 for what belongs to no UAV); autopilot i publishes its commands under autopilot/<i>;
agent i its status under agent/<i>; the ground station its mission under gcs/0.
"""

from __future__ import annotations

PREFIX = "tetherlab"

# stream -> message type name, for the docs and for tools that list the key space
STREAMS = {
    "clock": "Clock",
    "tick": "Tick",  # world/<i>/tick: the clock at the agents' rate, with UAV i's positions
    "truth": "Truth",
    "uwb": "PayloadPosition",
    "events": "JSON",
    "status": "JSON",
    "ended": "text",  # world/0/ended: why the world stopped, its last word
    "imu": "Imu",
    "optitrack": "Pose",
    "rtk": "GnssFix",
    "gps": "GnssFix",
    "actuators": "ActuatorCommand",
    "state": "AgentStatus",  # also a liveliness token: agent i's process is alive
    "summary": "JSON",  # agent/<i>/summary: its summary as it ends
    "mission": "JSON",
    "over": "text",  # gcs/0/over: the run is over (why); the world stops stepping on it
}


def key(run: str, role: str, ident: int, stream: str) -> str:
    if stream not in STREAMS:
        raise ValueError(f"unknown stream {stream!r}")
    return f"{PREFIX}/{run}/{role}/{ident}/{stream}"


def world_key(run: str, stream: str, uav: int = 0) -> str:
    return key(run, "world", uav, stream)


def ended_key(run: str) -> str:
    """The world's last word: why it stopped (text). Processes that wait on the world
    (agents, autopilots, the ground station) stop with it, saying so."""
    return world_key(run, "ended")


def actuator_key(run: str, uav: int) -> str:
    return key(run, "autopilot", uav, "actuators")


def agent_key(run: str, uav: int) -> str:
    return key(run, "agent", uav, "state")


def agent_summary_key(run: str, uav: int) -> str:
    """Agent I's summary (JSON) as it ends: the ground station keeps it in the run directory,
    so a run whose roles are on other hosts has every agent's figures where its report is."""
    return key(run, "agent", uav, "summary")


def mission_key(run: str) -> str:
    return key(run, "gcs", 0, "mission")


def over_key(run: str) -> str:
    """The ground station's word that the run is over (text: why). The world stops stepping
    on it, so that no figure of the run counts sim time stepped after its end."""
    return key(run, "gcs", 0, "over")
