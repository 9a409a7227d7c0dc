"""tetherlab's built-in autopilots stepped in the world's process (autopilot/host.py): each
its own MAVLink endpoint, as `tetherlab autopilot` serves it, with no Zenoh round trip per
frame. The world hands each its samples and Clock by a call; its command comes back by one.
"""

from __future__ import annotations

import numpy as np

from ...autopilot.host import AutopilotHost
from ...autopilot.process import compile_kernels
from ...bus import messages as m
from ...world import kernels as ph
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
        self._init_standing()

    def _init_standing(self) -> None:
        """The standing answers (AutopilotHost.on_clock): row k (UAV self.uavs[k]) answered
        frame standing_frame[k] with wrench standing_wrench[k], newer than any command of it
        in `latest`; -1: its newest answer is in `latest`."""
        n = len(self.uavs)
        self._row_of = {u: k for k, u in enumerate(self.uavs)}
        self._standing_frame = np.full(n, -1, dtype=np.int64)
        self._standing_wrench = np.zeros((n, 4))
        self._world_rows = np.array([u - 1 for u in self.uavs], dtype=np.int64)
        self._n_standing = 0  # rows with standing_frame >= 0
        self._all_stood = -1  # the frame every row last answered standing (-1: since changed)

    compile_group = "autopilot"  # the same kernels as a `tetherlab autopilot` process's

    def warm_up(self) -> None:
        compile_kernels()
        imu.compile_kernels()

    def open(self, session) -> None:
        self.host.start(session, self.take, self.stand)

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
        row = self._row_of[uav]
        if self._standing_frame[row] >= 0:
            self._standing_frame[row] = -1
            self._n_standing -= 1
            self._all_stood = -1

    def stand(self, rows: list[int], frame: int, wrench: np.ndarray) -> None:
        """The autopilots of `rows` answered `frame` with their standing wrench (rows of
        `wrench`): flown as the commands they stand for, without one made."""
        if len(rows) == len(self.uavs):
            self._standing_frame[:] = frame
            self._standing_wrench[:] = wrench
            self._n_standing, self._all_stood = len(rows), frame
        else:
            self._standing_frame[rows] = frame
            self._standing_wrench[rows] = wrench[rows]
            self._n_standing = int(np.count_nonzero(self._standing_frame >= 0))
            self._all_stood = -1

    def missing(self, frame, lockstep):
        if not lockstep or self._all_stood >= frame:
            return []
        latest, standing = self.latest, self._standing_frame
        return [
            u
            for k, u in enumerate(self.uavs)
            if standing[k] < frame and (u not in latest or latest[u].frame < frame)
        ]

    def apply(self, step, rotor_cmd, tension_n) -> None:
        n = self._n_standing
        if n == 0:
            super().apply(step, rotor_cmd, tension_n)
            return
        p = self.port.physics.p
        if n == len(self.uavs):  # the usual frame: every row's standing wrench, one call
            w = self._standing_wrench
            ph.mix_into(w, self._world_rows, n, p.mix_inv, p.rotor_thrust_max_n, rotor_cmd)
            return
        standing = self._standing_frame >= 0
        k = 0  # as CommandDriver.apply, the standing rows' wrenches with the commands'
        for row, u in enumerate(self.uavs):
            if standing[row]:
                self._wrench[k] = self._standing_wrench[row]
            else:
                c = self.latest.get(u)
                if c is None:
                    continue
                if c.kind == m.ACT_ROTOR:
                    rotor_cmd[u - 1] = c.values
                    continue
                self._wrench[k] = c.values
            self._rows[k] = u - 1
            k += 1
        if k:
            ph.mix_into(self._wrench, self._rows, k, p.mix_inv, p.rotor_thrust_max_n, rotor_cmd)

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
