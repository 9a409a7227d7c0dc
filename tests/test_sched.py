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
