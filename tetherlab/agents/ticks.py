"""Where an agent's 10 Hz tick comes from: the world's clock for its UAV, or this computer's
wall clock for a vehicle flown elsewhere. Either answers one question, "wait until the
tick at step `target` (or a later one) and say its step", calling `idle()` while it waits
(the agent pumps its MAVLink and repeats its state then) and giving up at a stop.

A tick source knows nothing of MAVLink or the bus's keys: the agent's inbox (what the bus's
receive thread put: arrival wall clock ns, bytes) and a clock are all it reads, so a test
hands it items and a clock of its own.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable

from ..bus import messages as m

Idle = Callable[[], None]
Stopped = Callable[[], bool]


class WorldTicks:
    """The world's ticks of one UAV (m.Tick). `world_id` is the scenario's: a tick of
    another world (another scenario on the same run name) is dropped and said to be, as a
    malformed one is (`drop(stream, why)`). `realtime`: the world waits for no agent, so a
    tick waited for is followed by every newer one that has come meanwhile (`catch_up`).
    The position samples each tick taken carries, passed over or not, wait in `samples`
    (oldest first) for the agent to read (`take_samples`)."""

    def __init__(
        self,
        inbox: queue.Queue,
        world_id: int,
        *,
        drop: Callable[[str, object], None],
        other_world: Callable[[m.Clock], str],
        realtime: bool,
        tick_steps: int,
    ):
        self.inbox = inbox
        self.world_id = world_id
        self.drop, self.other_world = drop, other_world
        self.realtime = realtime
        self.tick_steps = tick_steps
        self.receive_lag = m.ReceiveLag("world tick")
        self.passed_over = 0  # realtime: ticks gone by while the agent was late
        self.samples: list[bytes] = []

    def start(self) -> None:
        """The world's clock needs no start: its ticks say their step."""

    def take(self, item: tuple[int, bytes]) -> m.Clock | None:
        """One inbox item decoded: its tick's clock, or None (dropped, with its samples)."""
        received, data = item
        try:
            tick = m.Tick.decode(data)
            clock = tick.clock
            if clock.world != self.world_id:
                raise m.DecodeError(self.other_world(clock))
            self.receive_lag.add(clock.sent_unix_ns, received)
            self.samples += tick.samples
            return clock
        except m.DecodeError as err:
            self.drop("tick", err)
            return None

    def take_samples(self) -> list[bytes]:
        """The position samples the ticks taken so far carried, oldest first; then none."""
        out, self.samples = self.samples, []
        return out

    def wait(self, step: int, target: int, stopped: Stopped, idle: Idle) -> int:
        """The step of the first tick at `target` or later (realtime: the newest that has
        come), or `step` unchanged at a stop."""
        while not stopped():
            try:
                item = self.inbox.get(timeout=0.05)
            except queue.Empty:
                idle()
                continue
            tick = self.take(item)
            if tick is not None and tick.step >= target:
                step = tick.step
                break
        return self.catch_up(step) if self.realtime else step

    def catch_up(self, step: int) -> int:
        """Realtime: the ticks that have arrived since, and on from the newest one. A 10 Hz
        loop that is late (a wait for an ACK, a slow period) goes on from now, as it would on
        a vehicle, instead of running through stale ticks back to back; the ticks it passes
        over are counted (`passed_over`)."""
        while True:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return step
            tick = self.take(item)
            if tick is not None and tick.step > step:
                self.passed_over += (tick.step - step) // self.tick_steps
                step = tick.step


class WallTicks:
    """A vehicle with no world: ticks on this computer's monotonic clock, counted from
    `start()` (the agent's READY), one every period of `rate_hz` steps' worth."""

    def __init__(self, rate_hz: int, clock: Callable[[], float] = time.monotonic):
        self.rate_hz = rate_hz
        self.clock = clock
        self.wall0 = clock()
        self.passed_over = 0  # never: a wall tick waits for its time, late or not
        self.receive_lag = m.ReceiveLag("world tick")  # no world: no samples, said so

    def start(self) -> None:
        self.wall0 = self.clock()

    def wait(self, step: int, target: int, stopped: Stopped, idle: Idle) -> int:
        due = self.wall0 + target / self.rate_hz
        while (left := due - self.clock()) > 0 and not stopped():
            idle()
            time.sleep(min(0.002, max(left, 0.0)))
        return target
