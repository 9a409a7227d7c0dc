"""The live view: an observer on the bus that feeds Rerun as the run flies.

It hears the world's truth, the agents' states (their phase changes go on the events'
timeline) and the world's events (docs/bus.md) and logs them with the replay's calls
(rerun_view.py), at most `rate_hz` frames a second of wall time, the newest each time.
Mode changes and failsafes are the vehicles' MAVLink (the ground station's events.jsonl):
a replay shows them, the live view does not. It never slows the run: the publishers block
when a receiver's link is full (bus/session.py), so its receive threads only drop each
sample into a ring (the newest few kept, zenoh's RingChannel) and its own thread takes from
there. It serves Rerun's web viewer from the wheel on this machine (and Rerun's gRPC stream,
for a native viewer or a client): nothing beyond localhost.
"""

from __future__ import annotations

import json
import time

import numpy as np

from ..bus import messages as m
from ..bus.keys import PREFIX, over_key, world_key
from ..bus.session import newest_samples
from ..model.trajectory import Sinusoid
from ..runtime.shell import ProcessShell, ShellSummary
from . import rerun_view, scene
from .recording import payload_desired


class LiveView(ProcessShell):
    """`cfg`: the run's scenario (its UAV profile, tethers and limits draw the scene)."""

    def __init__(
        self,
        cfg,
        *,
        run=None,
        endpoint=None,
        router=None,
        rate_hz: float = 15.0,
        web_port: int = 0,
        grpc_port: int | None = None,
    ):
        if cfg.scenario.bus.certs_dir:
            raise ValueError(
                "the live view does not join a secured bus ([bus] certs_dir): no certificate "
                "role of the run's access policy is an observer's; replay the run afterwards "
                "(tetherlab view RUN_DIR)"
            )
        super().__init__(cfg, "view", run=run, endpoint=endpoint, router=router)
        sc = cfg.scenario
        self.cfg, self.rate_hz = cfg, rate_hz
        self.web_port, self.grpc_port = web_port, grpc_port
        self.tethered = sc.tethers is not None  # a scenario of free UAVs has none
        self.trajectory = (
            Sinusoid.from_config(sc.trajectory) if self.tethered and sc.trajectory else None
        )
        self.track_at_s = sc.mission.track_at_s
        self.attachment_m = sc.tethers.attachment_m if self.tethered else None
        self.margin_n = scene.hover_margin_n(cfg.uav.thrust_max_n, cfg.uav.mass_kg)
        self.arms_m = scene.rotor_arms(cfg.uav.arm_length_m)
        self.physics_rate_hz = sc.world.physics_rate_hz
        self.parted_at = np.full(cfg.n_uavs, np.inf)
        self.frames = 0  # truth frames logged
        self.heard = 0  # truth samples taken from the ring
        self.agent_samples = 0
        self.events = 0
        self.phases: dict[int, str] = {}  # each agent's phase as last heard
        self.url: str | None = None

    def run(self, ready=None) -> dict:
        import rerun as rr

        stream = rerun_view.new_stream(self.run_name)
        grpc = stream.serve_grpc(grpc_port=self.grpc_port)
        rr.serve_web_viewer(web_port=self.web_port, open_browser=False, connect_to=grpc)
        self.url = grpc
        rerun_view.log_static(
            stream, self.cfg.n_uavs, self.tethered, self.cfg.scenario.world.ground.height_m
        )
        tension_min = self.cfg.scenario.tethers.tension_min_n if self.tethered else None
        limits = rerun_view.limits_of(self.cfg.uav.thrust_max_n, tension_min, self.margin_n)
        t0 = time.monotonic()
        try:
            with self.open_session() as session:
                run = self.run_name
                truth = session.declare_subscriber(world_key(run, "truth"), newest_samples(2))
                agents = session.declare_subscriber(
                    f"{PREFIX}/{run}/agent/*/state", newest_samples(8 * self.cfg.n_uavs)
                )
                subs = [
                    session.declare_subscriber(
                        world_key(run, "events"),
                        lambda s: self.inbox.put(("event", s.payload.to_bytes())),
                    ),
                    session.declare_subscriber(
                        over_key(run), lambda s: self.inbox.put(("over", s.payload.to_bytes()))
                    ),
                    self.follow_world(session),
                ]
                if ready:
                    ready({"run": run, "grpc": grpc, "web_port": self.web_port})
                period = 1.0 / self.rate_hz
                while not self.stopped:
                    self._take_events(stream)
                    self._take_agents(stream, agents)
                    self._take_truth(stream, truth, limits)
                    self.wait_stopped(period)
                self._take_events(stream)
                self._take_agents(stream, agents)
                self._take_truth(stream, truth, limits)
                for s in [truth, agents, *subs]:
                    s.undeclare()
        finally:
            stream.flush()
        return self.summary(time.monotonic() - t0)

    def _take_truth(self, stream, ring, limits) -> None:
        newest = None
        while (s := ring.try_recv()) is not None:
            newest = s
            self.heard += 1
        if newest is None:
            return
        try:
            t = m.Truth.decode(newest.payload.to_bytes())
        except m.DecodeError as err:
            self.drop("truth", err)
            return
        t_s = t.step / self.physics_rate_hz
        ties = (
            scene.tie_points(t.uav_pos_m, t.uav_quat, self.attachment_m) if self.tethered else None
        )
        states = scene.tether_states(t_s, t.tension_n, self.parted_at)
        one = {
            "pos": t.uav_pos_m[None],
            "quat": t.uav_quat[None],
            "ties": None if ties is None else ties[None],
            "payload": t.payload_pos_m[None],
            "tension": t.tension_n[None],
            "thrust": t.thrust_n[None],
            "states": states[None],
            "payload_des": None
            if self.trajectory is None
            else payload_desired(self.trajectory, self.track_at_s, np.array([t_s])),
        }
        columns = rerun_view.truth_columns(
            **one, arms_m=self.arms_m, margin_n=self.margin_n, limits=limits
        )
        rerun_view.send(stream, np.array([t_s]), columns)
        self.frames += 1

    def _take_agents(self, stream, ring) -> None:
        """The newest state of each agent since the last frame."""
        newest: dict[int, m.AgentStatus] = {}
        while (s := ring.try_recv()) is not None:
            try:
                a = m.AgentStatus.decode(s.payload.to_bytes())
            except m.DecodeError as err:
                self.drop("agent_state", err)
                continue
            if 1 <= a.uav <= self.cfg.n_uavs and (
                a.uav not in newest or a.step >= newest[a.uav].step
            ):
                newest[a.uav] = a
            self.agent_samples += 1
        for uav, a in newest.items():
            t_s = a.step / self.physics_rate_hz
            columns = rerun_view.agent_columns(uav, a.pos_des_m[None], a.pos_meas_m[None])
            rerun_view.send(stream, np.array([t_s]), columns)
            phase = m.PHASES[a.phase]
            if self.phases.get(uav) != phase:  # a phase change, on the events' timeline
                self.phases[uav] = phase
                e = {"t_s": t_s, "kind": "phase", "body": f"uav{uav}", "phase": phase}
                rerun_view.log_event(stream, e)
                self.events += 1

    def _take_events(self, stream) -> None:
        while not self.inbox.empty():
            kind, raw = self.inbox.get_nowait()
            try:
                e = json.loads(raw) if kind == "event" else {"kind": "over", **json.loads(raw)}
            except ValueError as err:
                self.drop(kind, err)
                continue
            if not isinstance(e, dict):
                self.drop(kind, "not a JSON object")
                continue
            if kind == "over":
                e.setdefault("body", "gcs")
            self.parted_at = np.minimum(self.parted_at, scene.parted_at([e], self.cfg.n_uavs))
            rerun_view.log_event(stream, e)
            self.events += 1

    def summary(self, wall_s: float) -> dict:
        return {
            **ShellSummary.as_dict(self.shell_summary),
            "truth_frames_shown": self.frames,
            "rate_hz": self.rate_hz,
            "truth_samples_heard": self.heard,
            "agent_samples": self.agent_samples,
            "events": self.events,
            "wall_time_s": wall_s,
            "grpc": self.url,
        }
