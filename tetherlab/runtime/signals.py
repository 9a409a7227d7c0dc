"""Signal handlers that act off the signal's frame.

A Python handler runs on the main thread between two of its bytecodes, wherever that thread
is. One that takes a lock the thread holds just then waits for itself for good: an Event's,
which `Event.wait` holds on its way in and out (a launcher polls one five times a second),
or its own, if a second signal comes while the first one's handler holds it (a killed
launcher's children get its death signal once for each of its threads that ends, a burst).
The handlers here only put the signal on a SimpleQueue, whose put is reentrant, and a thread
of their own calls the action, one signal after another.
"""

from __future__ import annotations

import queue
import signal
import threading
from collections.abc import Callable

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def on_signals(action: Callable[[int], None], signals=STOP_SIGNALS) -> Callable[[], None]:
    """`action(signum)` for each of `signals` that comes, on a thread of its own. Returns
    `restore`: the handlers they replaced put back, and the thread ended once it has acted
    on every signal that came before (a caller that installs them once per call, as a
    rehearsal does, leaves no thread behind)."""
    came: queue.SimpleQueue = queue.SimpleQueue()

    def relay() -> None:
        while (signum := came.get()) is not None:
            action(signum)

    thread = threading.Thread(target=relay, name="signals", daemon=True)
    thread.start()
    old = {s: signal.signal(s, lambda signum, _frame: came.put(signum)) for s in signals}

    def restore() -> None:
        for s, handler in old.items():
            signal.signal(s, handler)
        came.put(None)
        thread.join()

    return restore
