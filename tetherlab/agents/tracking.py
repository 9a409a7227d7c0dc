"""The law an agent tracks its trajectory with, tick by tick, pure (no I/O, no clock): the
fixed-time ESO (eq. 35) with the output feedback of eq. 37, or the PID baseline with its own
velocity filter. The agent (process.py) hands it each tick's measured position, or says
there is none, and takes the acceleration command it sends as the autopilot's target.

The ESO's input is the acceleration the autopilot delivered: the command through the
autopilot's lag and the position's latency (`command_lag_s`, a first-order lag per tick).
The ESO runs under the PID too, so that its estimates are logged whichever law flies."""

from __future__ import annotations

import numpy as np

from .control import Pid, eso_output_feedback, saturate
from .observer import EsoGains, FixedTimeEso
from .velocity import VelocityKalman


class TrackingLaw:
    def __init__(
        self,
        controller: str,
        gains: EsoGains,
        period_s: float,
        *,
        k1: float,
        k2: float,
        pid: Pid,
        pid_accel_sigma_m_s2: float,
        position_sigma_m: float,
        accel_max_m_s2: tuple[float, float],
        command_lag_s: float,
    ):
        if controller not in ("eso", "pid"):
            raise ValueError(f"controller {controller!r}: expected eso or pid")
        self.controller = controller
        self.period_s = period_s
        self.eso = FixedTimeEso(gains, period_s)
        self.k1, self.k2 = k1, k2
        self.pid = pid
        self.pid_accel_sigma, self.position_sigma_m = pid_accel_sigma_m_s2, position_sigma_m
        self.accel_max = accel_max_m_s2
        # the PID baseline's velocity from positions (the ESO estimates its own): only for it
        self.own_velocity = self._velocity_filter()
        self.u = np.zeros(3)  # the last command, m/s² (ENU)
        self.delivered = np.zeros(3)  # the acceleration the autopilot delivered: u through its lag
        self.alpha = 1.0 - np.exp(-period_s / command_lag_s) if command_lag_s > 0 else 1.0

    def _velocity_filter(self) -> VelocityKalman | None:
        if self.controller != "pid":
            return None
        return VelocityKalman(self.pid_accel_sigma, self.position_sigma_m)

    @property
    def velocity_estimate(self) -> np.ndarray:
        return self.eso.velocity

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """ξ̂ of eq. 35, m/s²."""
        return self.eso.xi

    def tick(self) -> None:
        """A tick has passed: the delivered acceleration moves towards the command."""
        self.delivered += self.alpha * (self.u - self.delivered)

    def restart(self, r_m, t_obs_s: float) -> None:
        """Back after a loss of position: the observers start again from this sample (their
        predictions ran open-loop for the whole loss), the vehicle braked."""
        self.eso.reset(r_m, t_obs_s)
        self.own_velocity = self._velocity_filter()
        self.u[:] = 0.0
        self.delivered[:] = 0.0

    def measured(self, t_obs_s: float, r_m) -> None:
        """A new position sample, at its own time (measured, plus the latency the command
        model carries)."""
        self.eso.update(t_obs_s, r_m, self.delivered)
        if self.own_velocity is not None:
            self.own_velocity.update(t_obs_s, r_m)

    def predicted(self, tau_s: float) -> np.ndarray:
        """No new sample (an occlusion, a dropped fix): the observers predict instead of
        reading a standing UAV into ξ̂; the position the laws then take for the measured one
        (a held one would be further behind every tick of an outage)."""
        self.eso.predict(tau_s, self.delivered)
        if self.own_velocity is not None:
            self.own_velocity.predict(tau_s)
            return self.own_velocity.position.copy()
        return self.eso.x.copy()

    def command(self, r_m, r_d, v_d, a_d, v_measured=None) -> np.ndarray:
        """The tick's acceleration command (eq. 37, or the PID with `v_measured` when the
        sensor gave one fresh, else its own filter's), saturated as the autopilot flies it."""
        if self.controller == "eso":
            u = eso_output_feedback(
                r_m, self.eso.velocity, self.eso.xi, r_d, v_d, a_d, self.k1, self.k2
            )
        else:
            v = v_measured if v_measured is not None else self.own_velocity.velocity
            u = self.pid(r_m, v, r_d, v_d, a_d, self.period_s)
        if not np.all(np.isfinite(u)):
            raise FloatingPointError("the controller produced a non-finite command")
        self.u = saturate(u, self.accel_max[0], self.accel_max[1])  # and so the ESO's input
        return self.u
