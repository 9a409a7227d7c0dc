"""PX4 boards in HITL: the PX4 SITL driver's protocol (backends/px4/driver.py: the pre-roll
while a board boots, HIL_SENSOR every frame, HIL_GPS with each fix, the actuator outputs
applied) over serial links (serial_link.py), in realtime only: a board runs on its own clock,
so the world paces the sensors at the board's rate and applies the newest outputs as they
come, never waiting for one.

What a bench needs beyond SITL: a board that stops answering (its link closed, or no output
for [px4_hitl] board_timeout_s) stops the run, named; a frame flown on outputs older than
late_after_s is counted late; the round trip from a HIL_SENSOR to its answer is measured
(link.py RoundTrips), with the bytes each way, for the summary and the report.
"""

from __future__ import annotations

import time

from ..px4.driver import Px4Sitl
from .section import parse_device
from .serial_link import SerialLink


class BoardStopped(RuntimeError):
    """A board stopped answering mid-run: the run fails, naming it."""


class Px4Hitl(Px4Sitl):
    kind = "px4_hitl"
    reads_agent_release = False  # realtime only: nothing is gated
    realtime_only = True

    def __init__(self, port, uavs):
        super().__init__(port, uavs)
        h = port.cfg.scenario.px4_hitl
        self.hitl = h
        self.devices = {u: parse_device(h.devices[u - 1], h.baud) for u in uavs}
        self.late_frames = dict.fromkeys(uavs, 0)
        self.stepping = False  # the world's first frame has been applied

    @property
    def compile_group(self) -> str:
        return "px4"  # nothing of its own to compile

    def open(self, session) -> None:
        h = self.hitl
        self.link = SerialLink(
            self.devices,
            self.port.cond,
            self.port.drop,
            agent_port_base=None if h.agent_mavlink else h.agent_port_base,
            gcs_port=h.gcs_port,
        )
        rec = self.port.record_dir
        self.link.start(rec / "px4_link.jsonl" if rec else None)

    def ready_info(self) -> dict:
        return {
            "px4_hitl_boards": {
                u: {
                    "device": dev,
                    "baud": baud,
                    "agent": self.hitl.agent_mavlink[u - 1]
                    if self.hitl.agent_mavlink
                    else f"udp:127.0.0.1:{self.hitl.agent_port_base + u - 1}",
                }
                for u, (dev, baud) in self.devices.items()
            }
        }

    # ---- a board that stops -------------------------------------------------------------

    def _check_boards(self) -> None:
        # a closed link first, of any board: writing to it may have held the world's thread
        # (up to the write timeout), and the other boards' silence since is its consequence
        for u in self.uavs:
            if self.link.peers[u].closed:
                raise BoardStopped(
                    f"UAV {u}'s board on {self.devices[u][0]} stopped: its link closed "
                    f"({self.link.links[u].error})"
                )
        now = time.monotonic()
        for u in self.uavs:
            p = self.link.peers[u]
            dev = self.devices[u][0]
            if u in self.offset_us and now - p.actuator_wall > self.hitl.board_timeout_s:
                raise BoardStopped(
                    f"UAV {u}'s board on {dev} stopped answering: no HIL_ACTUATOR_CONTROLS "
                    f"for {now - p.actuator_wall:.1f} s (px4_hitl.board_timeout_s = "
                    f"{self.hitl.board_timeout_s})"
                )

    # ---- until the world steps ---------------------------------------------------------
    # A board runs on: it needs its sensors all the time, not only while it boots. Until the
    # world's first step (the start-up barrier waits for the agents too) every board, booted
    # or not, gets the vehicle at rest at its rate (the pre-roll's); the world's time then
    # starts where the pre-roll's ended.

    def serve(self) -> None:
        self._check_boards()
        super().serve()
        if not self.stepping:
            for u in self.offset_us:
                self._preroll(u)

    def start_frame(self, clock) -> None:
        self._check_boards()
        if self.stepping:
            super().start_frame(clock)
        else:
            for u in self.uavs:
                self._preroll(u)

    def missing_text(self, uavs) -> str:
        booting = [u for u in uavs if u not in self.offset_us]
        heard = [u for u in booting if self.link.peers[u].heartbeat is not None]
        silent = [f"UAV {u} on {self.devices[u][0]}" for u in booting if u not in heard]
        parts = []
        if silent:
            parts.append(f"no MAVLink from the board(s) of {', '.join(silent)}")
        if heard:
            parts.append(
                f"the board(s) of UAV(s) {heard} send HEARTBEAT but no HIL_ACTUATOR_CONTROLS "
                "(SYS_HITL = 1 and a HIL airframe? docs/hitl.md)"
            )
        return "; ".join(parts) or super().missing_text(uavs)

    # ---- the frame ----------------------------------------------------------------------

    def apply(self, step, rotor_cmd, tension_n) -> None:
        if not self.stepping:  # the first step: the world's time from the pre-roll's end
            self.stepping = True
            for u in self.offset_us:
                self.offset_us[u] = self.preroll_us[u]
        super().apply(step, rotor_cmd, tension_n)
        now = time.monotonic()
        late = self.hitl.late_after_s
        for u in self.uavs:
            if u in self.offset_us and now - self.link.peers[u].actuator_wall > late:
                self.late_frames[u] += 1

    def summary(self) -> dict:
        out = super().summary()
        if self.link is not None:  # (a link that never opened has no figures)
            out["px4_hitl"] = {
                u: {**self.link.figures(u), "late_frames": self.late_frames[u]} for u in self.uavs
            }
        return out
