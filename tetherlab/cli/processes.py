"""`world`, `autopilot`, `agent`, `gcs`: one process of a run each, in the foreground (what
`run` starts, and what a deployment starts by hand)."""

from __future__ import annotations

from pathlib import Path

from .common import (
    UsageError,
    _add_set,
    _backend,
    _links,
    _load,
    _serve,
    _uav_config,
    _uav_list,
    _with_overrides,
)


def cmd_world(args) -> int:
    from ..world.process import World

    cfg = _with_overrides(_load(args), args)
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration {args.duration}: must be positive")
    record = Path(args.record) if args.record else None
    w = cfg.scenario.world
    specs, gate_agents = list(args.driver or []), args.gate_agents
    if args.backend:  # the backend's driver flies every UAV, gated on the run's agents
        driver = _backend(args.backend).driver()
        if driver is None:
            raise UsageError(f"--backend {args.backend}: its vehicles are not simulated")
        specs, gate_agents = [*specs, f"{driver.kind}:all"], True
    drivers = _drivers(specs, cfg.n_uavs, list(w.scripted.uavs) if w.scripted else [])
    return _serve(
        "world",
        lambda: World(
            cfg,
            mode=args.mode,
            seed=args.seed,
            duration_s=args.duration,
            record_dir=record,
            speedup=args.speedup,
            drivers=drivers,
            gate_agents=gate_agents,
            supervised=args.supervised,
            **_links(args),
        ),
    )


def _drivers(specs: list[str], n: int, scripted: list[int]) -> dict[str, list[int]]:
    """`--driver KIND:UAVS` (repeated) as {kind: UAVs}; an error names the flag's value."""
    from ..world.drivers import assign, choosable

    out: dict[str, list[int]] = {}
    kinds = choosable()
    for spec in specs:
        kind, _, uavs = spec.partition(":")
        if kind not in kinds or not uavs:
            raise UsageError(
                f"--driver {spec!r}: expected KIND:UAVS, KIND one of {', '.join(kinds)} "
                "and UAVS like 1,2,3 or 'all'"
            )
        out.setdefault(kind, []).extend(_uav_list(uavs, n, f"--driver {kind}:"))
    try:
        assign(n, scripted, out)
    except ValueError as err:
        raise UsageError(str(err)) from None
    return out


def cmd_autopilot(args) -> int:
    from ..autopilot.process import Autopilot

    cfg = _uav_config(args)
    return _serve(
        "autopilot",
        lambda: Autopilot(
            cfg,
            args.id,
            dialect=args.dialect,
            tcp_port=args.port,
            gate_agent=args.gate_agent,
            **_links(args),
        ),
    )


def cmd_agent(args) -> int:
    from ..agents.process import Agent

    cfg = _uav_config(args)
    return _serve(
        "agent",
        lambda: Agent(
            cfg,
            args.id,
            mavlink_url=args.mavlink,
            controller=args.controller,
            backend=_backend(args.backend or "builtin"),
            sim_time_waits=args.sim_time_waits,
            params_file=Path(args.params) if args.params else None,
            write_params=args.write_params,
            **_links(args),
        ),
    )


def cmd_gcs(args) -> int:
    from ..gcs.station import GroundStation

    cfg = _load(args)
    if args.track_s is not None and args.track_s <= 0:
        raise UsageError(f"--track-s {args.track_s}: must be positive")
    return _serve(
        "gcs",
        lambda: GroundStation(
            cfg,
            Path(args.out),
            mode=args.mode,
            track_s=args.track_s,
            tlog=not args.no_tlog,
            tlog_urls=args.tlog_url,
            listen=args.listen,
            **_links(args),
        ),
    )


def add_commands(sub) -> None:
    w = sub.add_parser("world", help="run the world process: physics, sensors, Zenoh bus")
    w.add_argument("config")
    _add_set(w)
    w.add_argument("--run", help="run name in the Zenoh key space (default: [bus] run)")
    w.add_argument("--duration", type=float, metavar="S", help="sim time (default: plan's)")
    mode = w.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime")
    w.add_argument("--seed", type=int)
    w.add_argument("--record", metavar="DIR", help="write truth.csv, events, summary here")
    w.add_argument("--endpoint", help="Zenoh endpoint to listen on (default: [bus])")
    w.add_argument("--router", help="connect to this zenohd endpoint instead (client mode)")
    w.add_argument(
        "--script",
        choices=["hold"],
        help="fly every UAV by the world's scripted source (no autopilots)",
    )
    w.add_argument("--speedup", type=float, help="realtime: sim seconds per wall second")
    w.add_argument(
        "--driver",
        action="append",
        metavar="KIND:UAVS",
        help="how UAVS (1,2,3 or all) are flown; repeatable. hosted: tetherlab's autopilots "
        "inside this process (each its own MAVLink endpoint); ardupilot: ArduPilot SITL "
        "through its JSON physics backend on udp 9002 + 10 (b + I - 1), b = [ardupilot] "
        "instance_base; bus (every UAV not named): `tetherlab autopilot` processes over Zenoh",
    )
    w.add_argument(
        "--backend",
        metavar="KIND",
        help="fly every UAV with backend KIND's driver, gated on the run's agents (what "
        "`tetherlab run --autopilot KIND` starts the world with): builtin, ardupilot, px4, "
        "or a registered plugin's",
    )
    w.add_argument(
        "--gate-agents",
        action="store_true",
        help="the run has an agent per UAV: in lockstep step no hosted autopilot and answer no "
        "SITL frame past what the UAV's agent has released; in realtime start stepping once "
        "the agent of every UAV flown by an autopilot is up",
    )
    w.add_argument(
        "--supervised",
        action="store_true",
        help="started by a launcher that times the start-up: wait for every autopilot's "
        "first answer with no limit of its own (world.startup_timeout_s)",
    )
    w.set_defaults(func=cmd_world)

    a = sub.add_parser("autopilot", help="the built-in SITL autopilot of one UAV (MAVLink)")
    a.add_argument("config")
    _add_set(a)
    a.add_argument("--id", type=int, required=True, help="UAV id, 1..N")
    a.add_argument("--run")
    a.add_argument("--endpoint", help="the world's Zenoh endpoint (default: [bus])")
    a.add_argument("--router", help="connect through this zenohd endpoint")
    a.add_argument("--dialect", choices=["ardupilot", "px4"])
    a.add_argument("--port", type=int, help="TCP port (default 5760 + 10 (id - 1))")
    a.add_argument(
        "--gate-agent",
        action="store_true",
        help="lockstep with the agent: answer no clock past the agent's released step",
    )
    a.set_defaults(func=cmd_autopilot)

    ag = sub.add_parser("agent", help="UAV I's onboard computer: ESO + eq. 37 over MAVLink")
    ag.add_argument("config")
    _add_set(ag)
    ag.add_argument("--id", type=int, required=True, help="UAV id, 1..N")
    ag.add_argument("--run")
    ag.add_argument("--endpoint", help="the world's Zenoh endpoint (default: [bus])")
    ag.add_argument("--router")
    ag.add_argument("--mavlink", metavar="URL", help="the autopilot (pymavlink string)")
    ag.add_argument("--controller", choices=["eso", "pid"], help="default: [agent] controller")
    ag.add_argument(
        "--backend",
        metavar="KIND",
        help="what flies this UAV (default builtin): the agent looks up how its time runs "
        "against the autopilot and, where the backend fixes it, the autopilot's address",
    )
    ag.add_argument(
        "--sim-time-waits",
        action="store_true",
        help="the autopilot is not gated on this agent (a SITL started by hand): let sim "
        "time run while waiting for it, as --backend ardupilot and px4 do",
    )
    ag.add_argument(
        "--params",
        metavar="FILE",
        help="parameters the flight needs (NAME VALUE lines; FILE.parm an ArduCopter's, "
        "FILE.params a PX4's): checked after connecting, refusing to fly if one is missing or "
        "differs (a vehicle of the other firmware: skipped)",
    )
    ag.add_argument(
        "--write-params",
        action="store_true",
        help="with --params: set the parameters that differ instead of refusing",
    )
    ag.set_defaults(func=cmd_agent)

    g = sub.add_parser(
        "gcs", help="the ground station: mission, recording (tetherlab run starts it)"
    )
    g.add_argument("config")
    _add_set(g)
    g.add_argument("--out", required=True, metavar="DIR")
    g.add_argument("--run")
    g.add_argument("--endpoint", help="the world's Zenoh endpoint (default: [bus])")
    g.add_argument("--router")
    g.add_argument("--mode", choices=["lockstep", "realtime"])
    g.add_argument("--track-s", type=float, metavar="S", help="default: [mission] track_s")
    g.add_argument("--no-tlog", action="store_true", help="do not record MAVLink .tlog files")
    g.add_argument(
        "--listen",
        action="store_true",
        help="listen on the world's endpoint: the run's Zenoh rendezvous when no world runs",
    )
    g.add_argument(
        "--tlog-url",
        action="append",
        metavar="URL",
        help="record vehicle I from this MAVLink URL (one per UAV, in order; ArduPilot SITL: "
        "its SERIAL1, tcp 5762 + 10 k; PX4 SITL: its ground-station link, "
        "udpout:127.0.0.1:18570+k) instead of the autopilot's port",
    )
    g.set_defaults(func=cmd_gcs)
