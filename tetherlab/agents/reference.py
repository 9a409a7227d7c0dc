"""UAV I's desired trajectory r_id, ṙ_id, r̈_id against plan time τ (τ = 0 when tracking
starts), computed on board from what every agent shares: the scenario's payload trajectory and
formation through the tension-distribution planner (section 3, eq. 24: r_id = r_pd + L_i q_i),
or the UAV trajectory the scenario gives directly (the indoor experiment). Pure: no I/O."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..model.trajectory import Sinusoid
from ..scenario import Config, payload_trajectory, plan_scenario

if TYPE_CHECKING:  # the planner (scipy's optimiser and splines) only where a plan is made
    from ..model.planner import Plan


@dataclass
class UavReference:
    uav: int  # 1-based
    direct: Sinusoid | None = None  # given UAV trajectory
    plan: Plan | None = None  # or the payload plan...
    payload: Sinusoid | None = None  # ...and the payload trajectory it was made for

    def sample(self, tau_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r_d, v_d, a_d), ENU, at plan time τ (clamped to the plan's end)."""
        if self.direct is not None:
            s = self.direct.sample([tau_s])
            return s.pos_m[0], s.vel_m_s[0], s.acc_m_s2[0]
        tau_s = float(min(max(tau_s, 0.0), self.plan.t_s[-1]))
        return self.plan.uav_reference_row(tau_s, self.payload.sample([tau_s]), self.uav - 1)


# Planned beyond the mission's last tracked instant, so that the spline's end conditions
# (section 3's C² fit of q_i(t)) shape no sample that is flown.
PLAN_TAIL_S = 1.0


def reference_for(cfg: Config, uav_id: int, progress=None) -> UavReference:
    """`progress(done, total)`: the planner's, if it plans. The agent plans only what its
    mission tracks ([mission] track_s, which `--duration` sets), not the whole [plan]
    duration_s: a 30 s rehearsal of a 120 s plan plans a quarter of it."""
    sc = cfg.scenario
    if sc.uav_trajectories is not None:
        return UavReference(uav_id, direct=Sinusoid.from_config(sc.uav_trajectories[uav_id - 1]))
    plan = plan_scenario(cfg, progress, horizon_s=sc.mission.track_s + PLAN_TAIL_S)
    return UavReference(uav_id, plan=plan, payload=payload_trajectory(cfg))
