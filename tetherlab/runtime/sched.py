"""Scheduling for a process's threads: Linux SCHED_FIFO (realtime runs), asked for and given
back, or a nice value (the lockstep world).

A realtime run's processes share the machine's cores: at normal priority the scheduler
often ran another of the run's processes first when a world frame or an agent tick was due
(docs/vehicle-loop.md has the measurements). A flight stack's loop asks for a realtime
class for the same reason. Refused (not root, no CAP_SYS_NICE), a process runs on at normal
priority and says so in its summary."""

from __future__ import annotations

import gc
import os


def own_threads() -> list[int]:
    """The ids of this process's threads (Linux's /proc), or [0]: this thread alone."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def _set_all(policy: int, priority: int) -> None:
    # every thread so far; the ones started later inherit the caller's
    for tid in own_threads():
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
        except ProcessLookupError:
            pass  # a thread that ended since the listing: not a refusal


def ask_fifo(priority: int) -> str:
    """SCHED_FIFO at `priority` (1-99) for every thread of this process, if Linux grants
    it; 0 asks nothing. What the process got, for its summary."""
    if priority == 0:
        return "normal"
    if not hasattr(os, "sched_setscheduler"):
        return f"normal (SCHED_FIFO {priority} asked: not on this system)"
    try:
        _set_all(os.SCHED_FIFO, priority)
    except OSError as err:
        return f"normal (SCHED_FIFO {priority} refused: {err.strerror})"
    return f"SCHED_FIFO {priority}"


def agent_fifo_priority(base: int, world: int, n_uavs: int, uav: int) -> int:
    """Agent `uav`'s (1..n_uavs) SCHED_FIFO priority: a level of its own from `base` up,
    agent 1 highest, all below the world's `world` (0: the world asks none, 99 the top), as
    many levels as there are agents where the range has them and shared evenly where not.
    Why levels of their own: the agents' ticks come at the same instant, and Linux runs the
    threads of one level in the order they woke, a new order each tick, so an agent's tick
    intervals varied by as much as the whole queue's wait. In a fixed order each agent's
    wait is nearly the same every tick (docs/vehicle-loop.md); the wait itself is its
    receive lag in the report. 0 (`base`): no FIFO. A world asked at or below `base` leaves
    no level between: every agent at `base`, as given."""
    if base == 0:
        return 0
    if 0 < world <= base:
        return base
    top = world - 1 if world else 99
    levels = max(1, min(n_uavs, top - base + 1))
    return base + (n_uavs - uav) * levels // n_uavs


def ask_nice(nice: int) -> str:
    """This nice value for every thread of this process (Linux: nice is a thread's, and a
    new thread takes its creator's), if Linux grants it; 0 asks nothing."""
    if nice == 0:
        return "normal"
    try:
        for tid in own_threads():
            try:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
            except ProcessLookupError:
                pass  # a thread that ended since the listing: not a refusal (seen in CI)
    except OSError as err:
        return f"normal (nice {nice} refused: {err.strerror})"
    return f"nice {nice}"


def back_to_normal() -> None:
    """SCHED_OTHER again for every thread: what a process does after its realtime loop
    (writing its records, closing its sessions) must not hold back the ones still in
    theirs."""
    if hasattr(os, "sched_setscheduler"):
        try:
            _set_all(os.SCHED_OTHER, 0)
        except OSError:
            pass  # what was never granted needs no giving back


def freeze_start_up_objects() -> None:
    """Out of the garbage collector's reach: every object made so far (modules, the
    configuration, compiled kernels, the bus's and MAVLink's tables). Python's full
    collection walks them all: about 150,000 objects in the world, a 55 ms pause at the same
    sim time of every realtime run (11 world frames late at once); frozen, a full collection
    walks only what the loop made since. Called where a realtime loop starts (in lockstep the
    pause costs no deadline)."""
    gc.collect()
    gc.freeze()
