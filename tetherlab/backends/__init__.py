"""The backends: one package per way of flying the UAVs, and their registry.

- `builtin`: tetherlab's own autopilots, stepped in the world's process;
- `ardupilot`: one ArduCopter SITL per UAV, through the world's JSON physics bridge;
- `px4`: one PX4 SITL per UAV, through the world's simulator link;
- `px4_hitl` (`--autopilot px4-hitl:`): PX4 boards in HITL on serial links, the same
  protocol, realtime only;
- `mavlink`: vehicles flown elsewhere (real ones, SITL started by hand): no world.

Each is a `Backend` (base.py) registered here by its kind. Backends of other packages
register the same way: a module named in the environment variable TETHERLAB_BACKENDS
(comma-separated module names, imported by every process, so children see the same
registry), or an entry point in the group `tetherlab.backends` naming a Backend subclass.
"""

from __future__ import annotations

import importlib
import os
import re
from importlib.metadata import entry_points

from ..scenario import ConfigError, ScenarioBase
from .ardupilot import Ardupilot
from .base import AgentProfile, Backend, TimeMode
from .builtin import Builtin
from .mavlink import Mavlink
from .px4 import Px4
from .px4_hitl import Px4Hitl

PLUGINS_ENV = "TETHERLAB_BACKENDS"
ENTRY_POINT_GROUP = "tetherlab.backends"

KIND = re.compile(r"[a-z][a-z0-9_]*")  # a backend's kind: `--autopilot KIND`, section [KIND]
_REGISTRY: dict[str, type[Backend]] = {}
_plugins_loaded = False


def register(backend: type[Backend]) -> type[Backend]:
    """Make `backend` what `--autopilot KIND` and `--backend KIND` name (usable as a class
    decorator). A kind registered twice by different classes is refused, and so is a
    section under a name the scenario has already ([world], [agent], ...)."""
    if not (isinstance(backend, type) and issubclass(backend, Backend)):
        raise ConfigError(f"{backend!r}: not a tetherlab.backends.Backend subclass")
    kind = backend.kind
    if not KIND.fullmatch(kind or ""):
        raise ConfigError(
            f"backend {backend.__name__}: kind {kind!r} is not a name of [a-z][a-z0-9_]*"
        )
    if backend.section is not None:
        if kind in ScenarioBase.model_fields:
            raise ConfigError(
                f"backend {backend.__name__}: kind {kind!r} is a section of the scenario already"
            )
        try:  # a scenario that does not fly it has the section all the same, as its defaults
            backend.section()
        except Exception as err:  # noqa: BLE001 - a plugin's section: any failure is named
            raise ConfigError(
                f"backend {backend.__name__}: section [{kind}] needs a default for every key "
                f"({type(err).__name__}: {err})"
            ) from None
    have = _REGISTRY.get(kind)
    if have is not None and have is not backend:
        raise ConfigError(
            f"backend {backend.__module__}.{backend.__name__}: kind {kind!r} is "
            f"{have.__module__}.{have.__name__}'s already"
        )
    _REGISTRY[kind] = backend
    return backend


for _b in (Builtin, Ardupilot, Px4, Px4Hitl, Mavlink):
    register(_b)


def load_plugins() -> None:
    """Import the modules TETHERLAB_BACKENDS names and the entry points of the group
    `tetherlab.backends` (once they all loaded); a module that does not import or registers
    no backend, and an entry point that does not load or names another kind, are named."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    for name in filter(None, (s.strip() for s in os.environ.get(PLUGINS_ENV, "").split(","))):
        before = set(_REGISTRY)
        try:
            importlib.import_module(name)
        except Exception as err:  # noqa: BLE001 - any failure of a plugin is the user's to see
            raise ConfigError(
                f"{PLUGINS_ENV}: module {name!r} does not import: {type(err).__name__}: {err}"
            ) from err
        if set(_REGISTRY) == before and not any(b.__module__ == name for b in _REGISTRY.values()):
            raise ConfigError(
                f"{PLUGINS_ENV}: module {name!r} registers no backend "
                "(call tetherlab.backends.register(YourBackend) when it is imported)"
            )
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        where = f"entry point {ep.name} = {ep.value} ({ENTRY_POINT_GROUP})"
        try:
            backend = ep.load()
        except Exception as err:  # noqa: BLE001
            raise ConfigError(f"{where} does not load: {type(err).__name__}: {err}") from err
        if getattr(backend, "kind", None) != ep.name:
            raise ConfigError(f"{where}: its kind is {getattr(backend, 'kind', None)!r}")
        register(backend)
    _plugins_loaded = True


def registered() -> dict[str, type[Backend]]:
    """{kind: Backend class}, the plugins' included."""
    load_plugins()
    return dict(_REGISTRY)


def get(kind: str) -> type[Backend]:
    known = registered()
    if kind not in known:
        raise ConfigError(f"backend {kind!r}: not one of {', '.join(known)}")
    return known[kind]


def _usage(kind: str, backend: type[Backend]) -> str:
    """`--autopilot`'s form of a kind, as the command line writes it (a hyphen for _)."""
    name = kind.replace("_", "-")
    return f"{name}:{backend.args_usage}" if backend.args_usage else name


def parse_autopilot(spec: str | None, n_uavs: int, write_params: bool = False) -> Backend:
    """`--autopilot KIND[:ARGS]` (builtin | ardupilot:PATH | px4:PATH |
    px4-hitl:DEVICE[@BAUD],... | mavlink:URL,...)."""
    kind, _, rest = (spec or "builtin").partition(":")
    known = registered()
    # a kind is a name of [a-z0-9_] (its scenario section's); the command line takes the
    # hyphen that ArduPilot's and PX4's tools use too (px4-hitl)
    backend = known.get(kind) or known.get(kind.replace("-", "_"))
    if write_params and not (backend and backend.takes_write_params):
        takes = [_usage(k, b) for k, b in known.items() if b.takes_write_params]
        raise ConfigError(f"--write-params: only with --autopilot {' or '.join(takes)}")
    if backend is None or (backend.args_usage and not rest):
        usage = ", ".join(_usage(k, b) for k, b in known.items())
        raise ConfigError(f"--autopilot {spec!r}: expected {usage}")
    return backend.parse(rest, n_uavs, write_params)


__all__ = [
    "AgentProfile",
    "Backend",
    "TimeMode",
    "get",
    "load_plugins",
    "parse_autopilot",
    "register",
    "registered",
]
