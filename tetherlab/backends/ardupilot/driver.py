"""ArduCopter SITL through its JSON physics backend (json_bridge.py, the protocol in
json_frames.py): one SITL instance per UAV, -I{b + I - 1} with b = [ardupilot]
instance_base, on udp 9002 + 10 (b + I - 1).

SITL blocks on its reply, in both modes: each new servo packet is one frame, answered after
the world has stepped it with the state at the frame's end, so SITL's clock is the world's
and every instance moves through the same frames. With gate_agents (lockstep) the reply
waits until the UAV's agent has released the step, so what the agent sent SITL for the step
is there before SITL computes the next frame (docs/agents.md, the gate). A restarted SITL
gets its vehicle back as the run began.
"""

from __future__ import annotations

import time

import numpy as np

from ...world.drivers.base import Driver
from . import json_frames as aj
from .json_bridge import JsonBridge


class ArdupilotSitl(Driver):
    kind = "ardupilot"
    reads_agent_release = True  # SITL cannot be gated: its replies are

    def __init__(self, port, uavs):
        super().__init__(port, uavs)
        self.instance_base = port.cfg.scenario.ardupilot.instance_base
        self.initial = port.physics.state.copy()  # what a restarted SITL's vehicle gets back
        # SITL's --home: the ground below the world's origin; its NED positions count from it
        self.home_enu = np.array([0.0, 0.0, port.cfg.scenario.world.ground.height_m])
        self.answered: list[int] = []
        self.bridge: JsonBridge | None = None

    def open(self, session) -> None:
        ap = self.port.cfg.scenario.ardupilot
        self.bridge = JsonBridge(
            self.uavs,
            self.port.cond,
            self.port.drop,
            host=ap.json_bind,
            instance_base=self.instance_base,
        )
        rec = self.port.record_dir
        # a sample of the exchange (its first frames), for replay tests and bug reports
        self.bridge.start(rec / "ardupilot_json.jsonl" if rec else None)

    def ready_info(self) -> dict:
        return {
            "ardupilot_uavs": {
                u: f"udp:{self.port.cfg.scenario.ardupilot.json_bind}:"
                f"{aj.port_for(u, self.instance_base)}"
                for u in self.uavs
            }
        }

    def on_sample(self, uav, stream, msg) -> bool:
        return stream == "imu"  # SITL makes its own IMU from the reply: no one reads this

    def missing(self, frame, lockstep):
        return self.bridge.missing()  # SITL waits for its reply in both modes

    def missing_text(self, uavs) -> str:
        return f"no JSON frame from the ArduPilot SITL of UAV(s) {uavs}"

    def apply(self, step, rotor_cmd, tension_n) -> None:
        """Each UAV's new frame: its motor PWM through the profile's motor model."""
        self.answered = []
        for u in self.uavs:
            pkt, restarted = self.bridge.take(u)
            if restarted:
                self._reset_uav(u, step, rotor_cmd)
            if pkt is not None:
                rotor_cmd[u - 1] = aj.rotor_commands_from_pwm(pkt.pwm)
                self.answered.append(u)

    def _reset_uav(self, u: int, step: int, rotor_cmd) -> None:
        self.restore_vehicle(u, self.initial)
        rotor_cmd[u - 1] = self.initial.rotor_speed[u - 1]
        self.port.event(step, "autopilot_restart", f"uav{u}", what="ArduPilot SITL restarted")

    def end_frame(self, step, rotor_cmd, wind, force) -> None:
        """The state at `step` to each SITL that asked."""
        if not self.answered:
            return
        port = self.port
        if port.gate_agents:
            # nothing past step 0 before the agent says so
            release = port.agent_release
            deadline = time.monotonic() + port.cfg.scenario.world.lockstep_timeout_s
            late = port.wait(lambda: [u for u in self.uavs if step > release.get(u, 0)], deadline)
            for u in late:
                port.lockstep_timeout(u, f"agent {u} did not release step {step}")
        physics = port.physics
        s = physics.state
        accel = physics.evaluate(rotor_cmd, wind, force).accel_m_s2
        t = step / port.rate_hz
        for u in self.answered:
            i = u - 1
            self.bridge.reply(
                u,
                aj.reply_from_state(
                    t,
                    s.uav_pos_m[i],
                    s.uav_vel_m_s[i],
                    s.uav_quat[i],
                    s.uav_omega_rad_s[i],
                    accel[i],
                    self.home_enu,
                ),
            )

    def summary(self) -> dict:
        b = self.bridge
        return {
            "ardupilot_uavs": self.uavs,
            "json_resends": dict(b.resends) if b else {},
            "json_restarts": dict(b.restarts) if b else {},
        }

    def close(self, reason) -> None:
        if self.bridge is not None:
            self.bridge.close()
