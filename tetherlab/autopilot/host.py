"""Several built-in autopilots stepped inside the world process (the vehicle loop's fast
path, docs/vehicle-loop.md).

Each hosted autopilot is the same `Autopilot` as `tetherlab autopilot` runs in a process of
its own: its own MAVLink endpoint, system id, parameters, failsafes and state, so a client
sees the same vehicle. What changes is the transport between it and the physics: the world
hands it its sensor samples and each frame's Clock by a function call, in the order it makes
them, and takes its ActuatorCommand back the same way, instead of a Zenoh round trip per
frame through another process. The agents' states (the lockstep gate) still come over
Zenoh, and MAVLink over sockets: the threads that read them only fill one queue, and the
world's thread handles every item, in arrival order, between its frames.
"""

from __future__ import annotations

import queue
import time

from ..bus import messages as m
from ..bus.keys import PREFIX
from ..config import Config
from .process import Autopilot


class _Tagged:
    """An autopilot's inbox: its items go to the host's one queue, tagged with the UAV."""

    def __init__(self, q: queue.Queue, uav: int):
        self.q, self.uav = q, uav

    def put(self, item) -> None:
        self.q.put((self.uav, item))


class AutopilotHost:
    def __init__(self, cfg: Config, uavs: list[int], *, run: str, gate_agents: bool):
        self.queue: queue.Queue = queue.Queue()
        self.aps = {
            u: Autopilot(cfg, u, run=run, gate_agent=gate_agents, inbox=_Tagged(self.queue, u))
            for u in uavs
        }
        self.run_name = run
        self.gate_agents = gate_agents
        self.subs: list = []

    @property
    def uavs(self) -> list[int]:
        return list(self.aps)

    def start(self, session, take_command) -> None:
        """Open every MAVLink endpoint; `take_command(uav, ActuatorCommand)` gets each
        answer."""
        for u, ap in self.aps.items():
            ap.send_command = lambda cmd, u=u: take_command(u, cmd)
            ap.link.start()
        if self.gate_agents:
            put = self.queue.put
            for u in self.aps:
                self.subs.append(
                    session.declare_subscriber(
                        f"{PREFIX}/{self.run_name}/agent/{u}/state",
                        lambda s, u=u: put((u, ("agent", None, s.payload.to_bytes()))),
                    )
                )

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

    # ---- from the world's thread ------------------------------------------------------

    def on_sample(self, uav: int, stream: str, msg) -> None:
        """A sensor sample of `uav`, as the world measured it (no encoding on the way)."""
        self.aps[uav].on_sample(stream, msg)

    def on_clock(self, clock: m.Clock) -> None:
        """The frame's Clock to every autopilot: answered now, or (gated) once its agent
        has released the step, while `serve` handles what arrives."""
        for ap in self.aps.values():
            ap.on_sample("clock", clock)

    def serve(self, timeout_s: float) -> None:
        """Handle every queued item; if there was none, wait up to `timeout_s` for one."""
        try:
            items = [
                self.queue.get(timeout=timeout_s) if timeout_s > 0 else self.queue.get_nowait()
            ]
        except queue.Empty:
            return
        while True:
            try:
                items.append(self.queue.get_nowait())
            except queue.Empty:
                break
        for u, item in items:
            self.aps[u].handle_item(item)

    def waiting(self) -> list[int]:
        """UAVs whose autopilot holds a Clock it has not answered (its gate is shut)."""
        return [u for u, ap in self.aps.items() if ap.pending_clock is not None]

    def close(self, reason: str | None) -> None:
        for s in self.subs:
            s.undeclare()
        for ap in self.aps.values():
            ap.stop_reason = reason
            ap.link.close()

    def summaries(self) -> dict:
        return {str(u): ap.summary() for u, ap in self.aps.items()}


def wait_until(host: AutopilotHost | None, done, deadline: float, wait_other) -> bool:
    """Serve the host until `done()` or the deadline; `wait_other(timeout)` waits for
    answers from elsewhere when no hosted autopilot is waiting. True when done."""
    while not done():
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        if host is not None and host.waiting():
            host.serve(min(left, 0.05))
        else:
            if host is not None:
                host.serve(0)
            wait_other(min(left, 0.05))
    return True
