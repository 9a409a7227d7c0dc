"""tetherlab's built-in autopilots stepped in the world's process (autopilot/host.py): each
its own MAVLink endpoint, as `tetherlab autopilot` serves it, with no Zenoh round trip per
frame. The world hands each its samples and Clock by a call; its command comes back by one.
"""

from __future__ import annotations

from ...autopilot.host import AutopilotHost
from ...autopilot.process import compile_kernels
from ...world.drivers.commands import CommandDriver
from ...world.sensors import ImuSensor
from . import imu


class HostedAutopilots(CommandDriver):
    kind = "hosted"

    def __init__(self, port, uavs):
        super().__init__(port, uavs)
        self.host = AutopilotHost(
            port.cfg, self.uavs, run=port.run, gate_agents=port.gate_agents, cond=port.cond
        )

    compile_group = "autopilot"  # the same kernels as a `tetherlab autopilot` process's

    def warm_up(self) -> None:
        compile_kernels()
        imu.compile_kernels()

    def open(self, session) -> None:
        self.host.start(session, self.take)

    def ready_info(self) -> dict:
        return {"autopilots": self.host.ready_info()}

    def on_samples(self, stream, samples, rows) -> list[int]:
        self.host.on_samples(stream, samples, rows)
        return rows if stream == "imu" else []  # only an autopilot reads IMU: no one on the bus

    def sensor_lane(self, sensor):
        """An IMU with no latency goes straight into the estimators (imu.py)."""
        every = list(range(1, sensor.rows + 1))
        if not isinstance(sensor, ImuSensor) or sensor.latency_steps or sorted(self.uavs) != every:
            return None
        estimators = [self.host.aps[u].est for u in every]
        return imu.ImuLane(sensor, self.host.est_rows, estimators, self.port.rate_hz)

    def take(self, uav, msg) -> None:
        """A hosted autopilot's command: made by a call on the world's thread, the only one
        that reads `latest`, for a frame announced to it. The checks and the lock that a
        command arriving from another process needs are not needed."""
        self.latest[uav] = msg

    def start_frame(self, clock) -> None:
        # on the frame's wall time, with the MAVLink that arrived since the last frame
        self.host.serve()
        self.host.on_clock(clock)

    def serve(self) -> None:
        self.host.serve()

    def has_work(self) -> bool:
        return self.host.has_work()

    def missing_text(self, uavs) -> str:
        gated = (
            " (an autopilot gated on its agent answers once the agent has released the step)"
            if self.port.gate_agents
            else ""
        )
        return f"no actuator command from the hosted autopilot(s) of UAV(s) {uavs}{gated}"

    def summary(self) -> dict:
        return {"autopilots": self.host.summaries()}

    def close(self, reason) -> None:
        self.host.close(reason)
