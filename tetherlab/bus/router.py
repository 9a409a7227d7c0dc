"""A Zenoh router where zenohd is absent: a Python session in router mode routes as zenohd
does (the tests and `tetherlab bench multihost` use it; a lab runs zenohd).

usage: python -m tetherlab.bus.router ENDPOINT   -- prints READY once listening, runs until
SIGINT/TERM
"""

import json
import signal
import sys
import threading

import zenoh

done = threading.Event()
for s in (signal.SIGINT, signal.SIGTERM):
    signal.signal(s, lambda *_: done.set())
conf = {
    "mode": "router",
    "listen": {"endpoints": [sys.argv[1]]},
    "scouting": {"multicast": {"enabled": False}},
}
with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))):
    print("READY", flush=True)
    done.wait()
