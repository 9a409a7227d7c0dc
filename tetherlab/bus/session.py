"""Zenoh sessions as tetherlab configures them.

Default: peer mode on loopback with explicit endpoints and no multicast scouting. The world
listens on the configured endpoint and every other process connects to it; gossip is on so
that peers in that star also find each other (FIELD-NOTES: without it they only hear the hub).
With `router` set, every process is a client of that zenohd instead.

With `[bus] certs_dir` (a secured bus) every link is mutual TLS: a process shows the
certificate of its role and accepts only peers whose certificate the run's CA signed, and
every session applies the run's access policy (bus/access.py) to what crosses its links.
"""

from __future__ import annotations

import json
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import zenoh

from ..scenario import ConfigError
from .access import ROUTER, access_policy, roles_for


class BusError(ConfigError):
    """A bus setting that cannot work, naming what is wrong (exit 2, as bad input)."""


@dataclass(frozen=True)
class Security:
    """A secured bus as one role sees it: the run's CA, the role's certificate and key."""

    certs_dir: Path
    role: str
    n_uavs: int

    def file(self, name: str) -> Path:
        path = self.certs_dir / name
        if not path.is_file():
            raise BusError(
                f"secured bus: no {path} for role {self.role!r} (make the certificates "
                f"with: tetherlab certs {self.certs_dir} --uavs {self.n_uavs})"
            )
        return path

    def check(self) -> None:
        """A CA key beside the roles' keys lets whoever reads the directory (every host of
        the run) mint any role: refused, not warned, since a warning in a log goes unread
        and the remedy is one move."""
        ca_key = self.certs_dir / "ca.key"
        if ca_key.exists():
            raise BusError(
                f"secured bus: {ca_key} is the CA's private key, in the directory every role "
                "reads: with it any process there can make itself any role's certificate. "
                f"Move it out of {self.certs_dir} (e.g. to {self.certs_dir}.ca.key, where "
                "`tetherlab certs` now keeps it) and keep it where only you make certificates"
            )

    def zenoh_config(self, via_router: bool = False) -> dict:
        self.check()
        ca, cert, key = (
            self.file("ca.pem"),
            self.file(f"{self.role}.pem"),
            self.file(f"{self.role}.key"),
        )
        tls = {
            "root_ca_certificate": str(ca),
            "listen_private_key": str(key),
            "listen_certificate": str(cert),
            "connect_private_key": str(key),
            "connect_certificate": str(cert),
            "enable_mtls": True,
            "verify_name_on_connect": True,
        }
        return {
            "transport": {"link": {"tls": tls}},
            "access_control": access_policy(
                self.n_uavs, via_router=self.role if via_router else None
            ),
        }


def bus_security(cfg, role: str) -> Security | None:
    """The role's view of the scenario's secured bus, or None for an open one."""
    d = cfg.scenario.bus.certs_dir
    if d is None:
        return None
    security = Security((cfg.path.parent / d).resolve(), role, cfg.n_uavs)
    security.check()  # as the process is made, before it opens anything
    return security


def session_config(
    world_endpoint: str,
    listen: bool,
    router: str | None = None,
    security: Security | None = None,
) -> zenoh.Config:
    if security is not None:
        for ep in (world_endpoint, router):
            if ep and not ep.startswith("tls/"):
                raise BusError(
                    f"secured bus: endpoint {ep!r} is not tls/HOST:PORT (every link of a "
                    "secured bus is mutual TLS)"
                )
    if router:
        conf = {
            "mode": "client",
            "connect": {"endpoints": [router]},
            "scouting": {"multicast": {"enabled": False}},
        }
    else:
        conf = {
            "mode": "peer",
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
            # every peer listens (an ephemeral port for all but the world), so that gossip
            # can connect peers that talk to each other directly (agent -> autopilot)
            "listen": {"endpoints": [world_endpoint if listen else _ephemeral(world_endpoint)]},
            "connect": {"endpoints": [] if listen else [world_endpoint]},
        }
    # No shared memory: nothing here puts an SHM buffer, and Zenoh's implicit copy of
    # payloads over 3 kB into it cost one of the process's first such puts 7-10 ms of CPU
    # on the calling thread (a realtime world's second status at N = 16: a late frame in
    # most runs; docs/bus.md)
    conf["transport"] = {"shared_memory": {"enabled": False}}
    if security is not None:
        secured = security.zenoh_config(via_router=bool(router))
        conf["transport"].update(secured.pop("transport"))
        conf.update(secured)
    return zenoh.Config.from_json5(json.dumps(conf))


def _ephemeral(endpoint: str) -> str:
    """The same protocol and host as the world's endpoint, on a port the OS picks."""
    proto, _, addr = endpoint.partition("/")
    host = addr.rsplit(":", 1)[0]
    return f"{proto}/{host}:0"


def open_session(
    world_endpoint: str,
    listen: bool,
    router: str | None = None,
    security: Security | None = None,
) -> zenoh.Session:
    session = zenoh.open(session_config(world_endpoint, listen, router, security))
    if security is not None:
        _watch_peers(session, security, via_router=bool(router))
    return session


class _PeerWatch:
    """The peers of one secured session, by the common name on the certificate each showed
    (Zenoh's link `auth_identifier`). The access policy refuses, silently, everything from
    a peer whose certificate names no role of this run and sends it nothing; this is how a
    process learns that such a peer was there. Zenoh itself logs its refusals only at trace
    level (every allowed message too) and zenoh-python 1.10 does not pass its logs to
    Python's logging, so the link is the one cheap signal: one callback a link."""

    def __init__(self, roles: list[str], own: str):
        self.roles, self.own = set(roles), own
        self.live: dict[str, set[tuple[str, str, str]]] = {}  # name -> (zid, src, dst)
        self.strangers: dict[str, set[str]] = {}  # name -> every zid that showed it
        self.shared: dict[str, int] = {}  # role -> most processes showing it at once
        self.listener = None

    def on_link(self, event) -> None:
        link = event.link
        name = link.auth_identifier or "(no name)"
        zid = str(link.zid)
        new = False
        with _WATCH_LOCK:
            links = self.live.setdefault(name, set())
            if event.kind != zenoh.SampleKind.PUT:
                links.discard((zid, link.src, link.dst))
                return
            links.add((zid, link.src, link.dst))
            if name not in self.roles:
                new = zid not in self.strangers.setdefault(name, set())
                self.strangers[name].add(zid)
            elif name != "observer":  # several watching tools are no intrusion
                at_once = len({z for z, _, _ in links}) + (name == self.own)
                if at_once > 1:
                    self.shared[name] = max(at_once, self.shared.get(name, 0))
        if new:
            print(
                f"bus ({self.own}): peer {zid} shows a certificate of the run's CA for "
                f"{name!r}, no role of this run: the access policy refuses all it sends "
                "and sends it nothing",
                file=sys.stderr,
            )


_WATCH_LOCK = threading.Lock()
_WATCHES: dict[str, _PeerWatch] = {}  # session zid -> its watch


def _watch_peers(session: zenoh.Session, security: Security, via_router: bool) -> None:
    roles = roles_for(security.n_uavs) + ([ROUTER] if via_router else [])
    watch = _PeerWatch(roles, security.role)
    with _WATCH_LOCK:
        _WATCHES[str(session.info.zid())] = watch
    # kept with the watch, and ended with the session (history: the links already open)
    watch.listener = session.info.declare_link_events_listener(watch.on_link, history=True)


def intruder_counts() -> dict:
    """The intruders this process's secured sessions saw, by certificate name: `strangers`,
    the processes whose certificate names no role of this run (linked, and refused all they
    send by the policy: what they tried is not seen); `shared_roles`, a role's certificate
    shown by more than one process at once (a copied key: the policy cannot tell them apart,
    so only the count says it). Empty on an open bus, or when no intruder linked."""
    with _WATCH_LOCK:
        watches = list(_WATCHES.values())
        strangers: dict[str, set[str]] = {}
        shared: dict[str, int] = {}
        for w in watches:
            for name, zids in w.strangers.items():
                strangers.setdefault(name, set()).update(zids)
            for name, k in w.shared.items():
                shared[name] = max(k, shared.get(name, 0))
    out: dict = {}
    if strangers:
        out["strangers"] = {name: len(z) for name, z in sorted(strangers.items())}
    if shared:
        out["shared_roles"] = dict(sorted(shared.items()))
    return out


def declare_publisher(session: zenoh.Session, key: str):
    # Reliable and blocking: a sample is never dropped under a burst (FIELD-NOTES: DROP lost
    # a quarter of a burst).
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.DATA,
        reliability=zenoh.Reliability.RELIABLE,
    )


def newest_samples(capacity: int):
    """A subscriber handler that keeps the newest `capacity` samples in a ring on the receive
    thread (read with `try_recv`): for a stream read now and then, not sample by sample."""
    return zenoh.handlers.RingChannel(capacity)


def declare_presence(session: zenoh.Session, key: str):
    """A liveliness token at `key`: while this process's session lives, its peers see it;
    when the process ends, however (a SIGKILL too: its links close), they hear it go."""
    return session.liveliness().declare_token(key)


def on_departure(session: zenoh.Session, key: str, gone):
    """`gone(key)` when a presence token at `key` (a wildcard may match several) ends."""

    def handler(sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            gone(str(sample.key_expr))

    return session.liveliness().declare_subscriber(key, handler)


def log_drop(who: str, stream: str, why, count: int) -> None:
    """A dropped bus sample on stderr: the first ten of a stream, then every thousandth
    with the count so far (every one is counted; a flood, or a world of another scenario
    whose every clock is refused, must not fill the log at the world's rate)."""
    if count <= 10 or count % 1000 == 0:
        more = " (logging every 1000th from here)" if count == 10 else ""
        print(f"{who}: dropped {stream} #{count}: {why}{more}", file=sys.stderr)
