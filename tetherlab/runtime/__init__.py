"""The process runtime: what runs tetherlab's processes, whichever they are.

- shell.py: the shell every process body stands in (its place on the bus, its stop, its
  inbox, the bus samples it dropped, that part of its summary);
- serve.py: a process body in the foreground and its control lines (READY, BUSY, STEPPING,
  PROGRESS, SUMMARY) to whoever started it;
- launcher.py: a group of children started, waited on by those lines, timed by their
  progress, stopped and reaped; watch.py: the witness that marks a run killed with it;
- signals.py: SIGINT and SIGTERM handled on a thread of their own, off the signal's frame;
- sched.py: SCHED_FIFO and nice asked for and given back, the collector's freeze;
- files.py: a run's files written whole or not at all, the room kept for run.json;
- netns.py: network namespaces as hosts (root on Linux).
"""
