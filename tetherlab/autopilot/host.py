"""Several built-in autopilots stepped inside the world process (the vehicle loop's fast
path, docs/vehicle-loop.md).

Each hosted autopilot is the same `Autopilot` as `tetherlab autopilot` runs in a process of
its own: its own MAVLink endpoint, system id, parameters, failsafes and state, so a client
sees the same vehicle. What changes is the transport between it and the physics: the world
hands it its sensor samples and each frame's Clock by a function call, in the order it makes
them, and takes its ActuatorCommand back the same way, instead of a Zenoh round trip per
frame through another process. The agents' states (the lockstep gate) still come over
Zenoh, and MAVLink over sockets: the threads that read them only fill one queue, and the
host's owner (the world's thread) handles every item, in arrival order, with `serve`.
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np

from ..bus import messages as m
from ..bus.keys import agent_key
from ..bus.session import on_departure
from ..scenario import Config
from .control import ControlRows
from .estimator import EstimatorRows, imu_rows, position_rows
from .process import Autopilot


class _Queue:
    """Every hosted autopilot's inbox items, tagged with the UAV, in arrival order; a put
    notifies `cond` (the one its owner waits on)."""

    def __init__(self, cond: threading.Condition):
        self.cond = cond
        self.items: deque = deque()

    def put(self, tagged) -> None:
        with self.cond:
            self.items.append(tagged)
            self.cond.notify_all()

    def take_all(self) -> list:
        with self.cond:
            items = list(self.items)
            self.items.clear()
        return items


class _Tagged:
    """An autopilot's inbox: its items go to the host's one queue, tagged with the UAV."""

    def __init__(self, q: _Queue, uav: int):
        self.q, self.uav = q, uav

    def put(self, item) -> None:
        self.q.put((self.uav, item))


class AutopilotHost:
    def __init__(self, cfg: Config, uavs: list[int], *, run: str, gate_agents: bool, cond=None):
        self.queue = _Queue(cond or threading.Condition())
        self.est_rows = EstimatorRows(len(uavs))  # every estimator's state: a row each
        self.ctl_rows = ControlRows(len(uavs))  # and every vehicle's control state
        self.aps = {
            u: Autopilot(
                cfg,
                u,
                run=run,
                gate_agent=gate_agents,
                inbox=_Tagged(self.queue, u),
                estimator_row=(self.est_rows, k),
                control_row=(self.ctl_rows, k),
            )
            for k, u in enumerate(uavs)
        }
        self.rate = cfg.scenario.world.physics_rate_hz
        self.dt = 1.0 / cfg.scenario.world.control_rate_hz
        self.run_name = run
        self.gate_agents = gate_agents
        self.subs: list = []
        self._routes: dict[tuple, tuple] = {}  # on_samples': (stream, rows) -> _route's
        self._every_row = np.array([ap.ctl_row for ap in self.aps.values()], dtype=np.int64)
        self._stand = None  # start's

    @property
    def uavs(self) -> list[int]:
        return list(self.aps)

    def start(self, session, take_command, stand=None) -> None:
        """Open every MAVLink endpoint; `take_command(uav, ActuatorCommand)` gets each
        answer, `stand(rows, frame, wrench)` the frame's standing answers (the rows whose
        autopilot answered by `answer_standing`: their command is wrench[row]); with no
        `stand`, every answer is a command."""
        self._stand = stand
        for u, ap in self.aps.items():
            ap.send_command = lambda cmd, u=u: take_command(u, cmd)
            ap.link.start()
        if self.gate_agents:
            put = self.queue.put
            for u in self.aps:
                key = agent_key(self.run_name, u)
                self.subs += [
                    session.declare_subscriber(
                        key, lambda s, u=u: put((u, ("agent", None, s.payload.to_bytes())))
                    ),
                    on_departure(session, key, lambda _k, u=u: put((u, ("agent_gone", None, b"")))),
                ]

    def ready_info(self) -> list[dict]:
        return [
            {
                "uav": u,
                "mavlink": f"tcp:127.0.0.1:{ap.tcp_port}" if ap.tcp_port else None,
                "udp_out": [f"udp:{h}:{p}" for h, p in ap.udp_out],
                "sysid": u,
                "dialect": ap.dialect.name,
                "gate_agent": self.gate_agents,
            }
            for u, ap in self.aps.items()
        ]

    # ---- from the owner's thread ------------------------------------------------------

    def on_samples(self, stream: str, samples, rows: list[int]) -> None:
        """A sensor's sample (world/sensors.py Samples) for the UAVs at `rows` (UAV - 1), as
        the world measured it (no encoding on the way)."""
        key = (stream, tuple(rows))
        route = self._routes.get(key)
        if route is None:
            if len(self._routes) > 256:  # dropouts make many subsets: keep the recent ones
                self._routes.clear()
            route = self._routes[key] = self._route(stream, rows)
        aps, ests, est_rows, sample_rows = route
        t_s = samples.step / self.rate
        if stream == "imu":
            imu_rows(ests, self.est_rows, samples.columns, sample_rows, t_s, est_rows)
            return
        if stream in ("rtk", "gps"):  # what GPS_RAW_INT reports
            for ap, j in zip(aps, rows, strict=True):
                ap.last_gnss = samples.message(j)
        if ests:
            position_rows(ests, self.est_rows, stream, samples.columns, sample_rows, t_s, est_rows)

    def _route(self, stream: str, rows: list[int]) -> tuple:
        """Who of `rows` takes a sample of `stream`, as on_samples hands it on: the
        autopilots, the estimators (all for the IMU; those that position on it otherwise),
        their rows in EstimatorRows and in the sample."""
        aps = [self.aps[j + 1] for j in rows]
        taking = [
            (ap, j) for ap, j in zip(aps, rows, strict=True)
            if stream == "imu" or ap.position_source == stream
        ]  # fmt: skip
        ests = [ap.est for ap, _ in taking]
        est_rows = np.array([e.row for e in ests], dtype=np.int64)
        return aps, ests, est_rows, np.array([j for _, j in taking], dtype=np.int64)

    def on_clock(self, clock: m.Clock) -> None:
        """The frame's Clock to every autopilot: answered now, or (gated) once its agent
        has released the step, while `serve` handles what arrives. Those that answer now
        take their control step together, in one compiled call (control.ControlRows)."""
        now = [ap for ap in self.aps.values() if ap.answers_now(clock)]
        frame, t_s = clock.frame, clock.time_s
        if now:
            ctl = self.ctl_rows
            rows = (
                self._every_row
                if len(now) == len(self.aps)
                else np.array([ap.ctl_row for ap in now])
            )
            ctl.step_rows(rows, frame, t_s, self.dt, self.est_rows)
            ctl.stepped_frame[rows] = -1  # taken (Autopilot.on_clock)
            flown = ctl.flown.tolist()
            # the frame's wrenches, read once: each command holds its row of this copy
            wrench = ctl.wrench.copy()
            thrust = wrench[:, 0].tolist()
        standing = []  # rows answered by the standing wrench, with nothing else due
        stand = self._stand
        for ap in self.aps.values():
            if now and ap is now[0]:  # answers now: no clock held for it
                now.pop(0)
                ap.pending_clock = None
                k = ap.ctl_row
                if flown[k]:
                    if stand is not None and ap.answer_standing(frame, t_s):
                        standing.append(k)
                    else:
                        ap.answer(frame, t_s, wrench[k], thrust[k])
                else:
                    ap.answer(frame, t_s, None, 0.0)
            else:
                ap.on_sample("clock", clock)
        if standing:
            stand(standing, frame, wrench)

    def serve(self) -> None:
        """Handle every queued item (MAVLink, agent states), in arrival order."""
        for u, item in self.queue.take_all():
            self.aps[u].handle_item(item)

    def has_work(self) -> bool:
        return bool(self.queue.items)

    def close(self, reason: str | None) -> None:
        for s in self.subs:
            s.undeclare()
        for ap in self.aps.values():
            ap.stop_reason = reason
            ap.link.close()

    def summaries(self) -> dict:
        return {str(u): ap.summary() for u, ap in self.aps.items()}
