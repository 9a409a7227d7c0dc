"""UAVs flown by the world's scripted source ([world.scripted]): a controller on ground
truth (world/scripted.py), no autopilot and nothing to wait for."""

from __future__ import annotations

import numpy as np

from ..scripted import TrackingController
from .base import Driver


class Scripted(Driver):
    kind = "scripted"
    answers = False

    def __init__(self, port, uavs):
        super().__init__(port, uavs)
        physics = port.physics
        self.controller = TrackingController(physics.p)
        self.hold_pos = physics.state.uav_pos_m.copy()  # "hold": where each UAV started
        self.rows = np.array([u - 1 for u in self.uavs])

    def warm_up(self) -> None:
        p = self.port.physics
        self.controller.command(p.state.copy(), np.zeros(p.p.n), self.hold_pos)

    def apply(self, step, rotor_cmd, tension_n) -> None:
        cmd = self.controller.command(self.port.physics.state, tension_n, self.hold_pos)
        rotor_cmd[self.rows] = cmd[self.rows]
