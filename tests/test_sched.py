"""Asking for a scheduling class or a nice value for every thread of the process."""

import os

from tetherlab.runtime import sched


def _gone_thread() -> int:
    """A thread id no thread has (above Linux's pid_max)."""
    limit = int(open("/proc/sys/kernel/pid_max").read())
    return limit + 1


def test_a_thread_that_ended_after_the_listing_is_no_refusal(monkeypatch):
    # seen in CI: a thread ended between the listing of /proc/self/task and setpriority
    # (ESRCH), and the world reported its nice value refused
    monkeypatch.setattr(sched, "own_threads", lambda: [_gone_thread()])
    assert sched.ask_nice(5) == "nice 5"
    assert sched.ask_fifo(10) == "SCHED_FIFO 10"
    # the calls did reach Linux: the same id given to it directly is a lookup error
    try:
        os.setpriority(os.PRIO_PROCESS, _gone_thread(), 5)
    except ProcessLookupError:
        pass
    else:
        raise AssertionError("a thread id above pid_max was found")


def test_zero_asks_nothing():
    assert sched.ask_nice(0) == "normal" and sched.ask_fifo(0) == "normal"


def test_each_agent_has_a_fifo_level_of_its_own_below_the_world_where_there_is_room():
    # the defaults: the world at 49, the last agent at 1
    levels = [sched.agent_fifo_priority(1, 49, 16, i) for i in range(1, 17)]
    assert levels == list(range(16, 0, -1))  # agent 1 highest, one level each
    assert sched.agent_fifo_priority(1, 49, 1, 1) == 1
    # more agents than the 48 levels below the world: shared evenly, in order, none above
    many = [sched.agent_fifo_priority(1, 49, 64, i) for i in range(1, 65)]
    assert many == sorted(many, reverse=True) and set(many) == set(range(1, 49))
    assert max(many.count(v) for v in set(many)) == 2
    # a scenario's own levels: the world at 10, the agents from 5: five levels for three
    # agents and for sixteen
    assert [sched.agent_fifo_priority(5, 10, 3, i) for i in (1, 2, 3)] == [7, 6, 5]
    assert {sched.agent_fifo_priority(5, 10, 16, i) for i in range(1, 17)} == {5, 6, 7, 8, 9}
    # a world that asks no FIFO leaves the agents the range up to 99
    assert sched.agent_fifo_priority(90, 0, 16, 1) == 99
    assert sched.agent_fifo_priority(0, 49, 16, 1) == 0  # 0: no FIFO
    # agents asked at or above the world: as given, never raised further above it
    assert {sched.agent_fifo_priority(5, k, 16, i) for k in (3, 5) for i in (1, 16)} == {5}
