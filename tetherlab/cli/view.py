"""`export` and `view`: a run in the formats and viewers robotics tools use (docs/view.md)."""

from __future__ import annotations

import sys
import threading
from pathlib import Path
from urllib.parse import quote

from ..runtime.signals import on_signals
from .common import UsageError, _add_set, _links, _load, _serve

EXTRA = "the view's libraries are an extra: pip install -e '.[view]'"


def _needs(module: str) -> None:
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise UsageError(f"{module} is not installed: {EXTRA}")


def _recording(run_dir: str):
    from ..view.recording import load_recording

    try:
        return load_recording(Path(run_dir))
    except ValueError as err:
        raise UsageError(str(err)) from None


def cmd_export(args) -> int:
    out = Path(args.out) if args.out else Path(args.dir) / f"run.{args.format}"
    if args.format == "mcap":
        _needs("foxglove")
        from ..view.mcap_export import export_mcap

        info = export_mcap(_recording(args.dir), out)
        n = sum(info["messages"].values())
        span = info["end_s"] - info["start_s"]
        print(
            f"{out}: {n} messages on {len(info['messages'])} channels, sim time "
            f"{info['start_s']:.2f}-{info['end_s']:.2f} s, {info['bytes'] / 1e6:.1f} MB "
            f"({info['bytes'] / 1e6 / max(span / 60.0, 1e-9):.1f} MB per minute); channels: "
            f"{Path(args.dir) / 'README.md'}"
        )
    else:
        _needs("rerun")
        from ..view.rerun_view import save_rrd

        info = save_rrd(_recording(args.dir), out)
        print(f"{out}: {info['truth_frames']} truth frames, {info['events']} events (rerun {out})")
    return 0


def _serve_until_interrupted(stream, args) -> None:
    import rerun as rr

    grpc = stream.serve_grpc(grpc_port=args.grpc_port)
    rr.serve_web_viewer(web_port=args.web_port, open_browser=not args.no_browser, connect_to=grpc)
    url = f"http://127.0.0.1:{args.web_port}/?url={quote(grpc, safe='')}"
    print(f"view: {url} (Rerun's web viewer, this machine only), stream {grpc}")
    print("Ctrl-C ends it", flush=True)
    done = threading.Event()
    # its own handlers: a shell's background job inherits SIGINT ignored, and a service
    # manager stops with SIGTERM
    on_signals(lambda _signum: done.set())
    done.wait()


def cmd_view(args) -> int:
    _needs("rerun")
    if args.bus:  # a run in flight
        if not args.source:
            raise UsageError("--bus: give the run's scenario too (tetherlab view CONFIG --bus ...)")
        from ..view.observer import LiveView

        if args.save:
            raise UsageError("--save: a finished run's (tetherlab view RUN_DIR --save FILE)")
        args.config, args.endpoint = args.source, args.bus
        cfg = _load(args)
        try:
            body = LiveView(
                cfg,
                rate_hz=args.rate,
                web_port=args.web_port,
                grpc_port=args.grpc_port,
                **_links(args),
            )
        except ValueError as err:
            raise UsageError(str(err)) from None
        return _serve("view", lambda: body)
    if not args.source:
        raise UsageError("give a run directory (tetherlab view RUN_DIR) or a run to follow (--bus)")
    from ..view.rerun_view import log_recording, new_stream

    rec = _recording(args.source)
    if args.until is not None:
        from ..view.recording import until

        if not rec.t_s[0] <= args.until:
            raise UsageError(f"--until {args.until}: the run starts at {rec.t_s[0]:g} s")
        rec = until(rec, args.until)
    stream = new_stream(rec.name)
    if args.save:
        stream.save(str(args.save))
    log_recording(rec, stream)
    if args.save:
        stream.flush()
        print(f"{args.save}: saved", file=sys.stderr)
        return 0
    _serve_until_interrupted(stream, args)
    return 0


def add_commands(sub) -> None:
    ex = sub.add_parser("export", help="a finished run as MCAP (Foxglove, ROS 2) or a Rerun .rrd")
    ex.add_argument("dir", metavar="RUN_DIR", help="a run directory (tetherlab run --out)")
    ex.add_argument("--format", choices=["mcap", "rrd"], default="mcap")
    ex.add_argument("--out", metavar="FILE", help="default: RUN_DIR/run.mcap (or .rrd)")
    ex.set_defaults(func=cmd_export)

    v = sub.add_parser(
        "view",
        help="a run in Rerun's viewer: a finished one (RUN_DIR) or one in flight (CONFIG --bus)",
    )
    v.add_argument(
        "source",
        nargs="?",
        metavar="RUN_DIR|CONFIG",
        help="a run directory, or with --bus the scenario of the run to follow",
    )
    v.add_argument(
        "--bus", metavar="ENDPOINT", help="follow a run in flight at this world endpoint"
    )
    v.add_argument("--run", help="the run's name on the bus (default: the scenario's [bus] run)")
    v.add_argument("--router")
    _add_set(v)
    v.add_argument("--rate", type=float, default=15.0, help="live: frames a second (15)")
    v.add_argument("--web-port", type=int, default=9090, help="the web viewer's port (9090)")
    v.add_argument("--grpc-port", type=int, default=9876, help="Rerun's stream port (9876)")
    v.add_argument("--no-browser", action="store_true", help="do not open a browser")
    v.add_argument("--save", metavar="FILE.rrd", help="write the recording to this file too")
    v.add_argument(
        "--until", type=float, metavar="S", help="replay: the run up to sim time S (as it stood)"
    )
    v.set_defaults(func=cmd_view)
