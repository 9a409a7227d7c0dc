"""`certs`, `ardupilot-params`: what a deployment needs made before a run."""

from __future__ import annotations

import sys
from pathlib import Path

from .common import (
    UsageError,
    _add_set,
    _load,
)


def cmd_certs(args) -> int:
    """A CA and a certificate per role for a secured bus ([bus] certs_dir)."""
    from ..bus.access import ROUTER, roles_for
    from ..bus.certs import CertsError, default_ca_key, make_certs

    out = Path(args.dir)
    if out.exists() and not out.is_dir():
        raise UsageError(f"tetherlab certs: {out} is not a directory")
    if args.uavs < 1:
        raise UsageError(f"--uavs {args.uavs}: a run flies at least one UAV")
    # a directory made for more UAVs keeps their keys: certificates no run of N needs
    beyond = sorted(
        f.name
        for f in (out.glob("*") if out.is_dir() else [])
        if f.suffix in (".pem", ".key")
        and any(
            f.stem.startswith(k)
            and f.stem[len(k) :].isdigit()
            and int(f.stem[len(k) :]) > args.uavs
            for k in ("agent", "autopilot")
        )
    )
    if beyond:
        raise UsageError(
            f"tetherlab certs: {out} holds certificates of UAVs beyond --uavs {args.uavs} "
            f"({', '.join(beyond[:4])}{', ...' if len(beyond) > 4 else ''}): remove them, "
            "or use a directory of its own for this UAV count"
        )
    hosts = args.host or ["127.0.0.1", "localhost"]
    ca_key = Path(args.ca_key) if args.ca_key else default_ca_key(out)
    try:
        written = make_certs(out, roles_for(args.uavs) + [ROUTER], hosts, ca_key=ca_key)
    except CertsError as err:
        raise UsageError(str(err)) from None
    reused = "" if ca_key in written else " (signed by the CA already there)"
    print(
        f"{out}: {len(written)} files for roles world, gcs, observer, agent1..{args.uavs}, "
        f"autopilot1..{args.uavs}, {ROUTER}{reused}, valid for {', '.join(hosts)}. "
        f"The CA's key is {ca_key}, outside {out}: keep it (and each role's .key) private, "
        "off the run's hosts. Use: [bus] certs_dir and tls/HOST:PORT endpoints"
    )
    return 0


def cmd_ardupilot_params(args) -> int:
    """The ArduCopter defaults of the scenario's UAVs (backends/ardupilot/sitl.sitl_argv
    writes the same for `run`): for SITLs started elsewhere, in containers or on other
    hosts."""
    from ..backends.ardupilot.params import defaults_text
    from ..backends.ardupilot.sitl import ardupilot_params

    cfg = _load(args)
    text = defaults_text(ardupilot_params(cfg))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


def add_commands(sub) -> None:
    apm = sub.add_parser(
        "ardupilot-params",
        help="the defaults file every UAV's ArduCopter SITL takes (--defaults), as `run` "
        "writes it (the system id goes as --sysid I)",
    )
    apm.add_argument("config")
    _add_set(apm)
    apm.add_argument("--out", metavar="FILE", help="write it here (default: stdout)")
    apm.set_defaults(func=cmd_ardupilot_params)

    ce = sub.add_parser(
        "certs", help="certificates for a secured bus: a CA and one per role ([bus] certs_dir)"
    )
    ce.add_argument("dir", help="where to write them (an existing CA there is reused)")
    ce.add_argument(
        "--uavs",
        type=int,
        required=True,
        metavar="N",
        help="agents and autopilots 1..N: the scenario's UAV count (a certificate for a UAV "
        "the run does not fly is refused by the run, so make exactly these)",
    )
    ce.add_argument(
        "--ca-key",
        metavar="PATH",
        help="the CA's private key, made there or reused from there; never inside DIR "
        "(default: DIR.ca.key beside DIR)",
    )
    ce.add_argument(
        "--host",
        action="append",
        metavar="HOST",
        help="a name or address the certificates are valid for, repeatable "
        "(default 127.0.0.1 and localhost; give every host a process listens on)",
    )
    ce.set_defaults(func=cmd_certs)
