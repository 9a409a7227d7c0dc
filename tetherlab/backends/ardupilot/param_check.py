"""The check an agent makes of an ArduCopter's parameters after connecting: every parameter
the run needs (the run's defaults.parm, or profiles/ardupilot/guided.parm for a vehicle flown
elsewhere) read back under each name it has had (params.names_of), the ones that differ set
when the user said so, and every one missing or different named.

The check talks through its client (the agent): `command`, `wait` (on the agent's clock,
sim or wall), the two MAVLink sends, and what the agent's reader filled in (`param_values`,
`flight_custom_version`)."""

from __future__ import annotations

from typing import Protocol

from ...mavlink import mavlink2 as ml
from ...mavlink.ack import CommandAck
from ...mavlink.dialects import BUILTIN_FLIGHT_CUSTOM_VERSION
from .params import names_of, same_value

# Sim time given to each batch of PARAM_REQUEST_READ when the agent waits in sim time
# (ArduPilot SITL). SITL takes each request at the same sim time every run (a TIMESYNC sent
# after a batch comes back with the same SITL time), but its PARAM_VALUEs reach the agent a
# tick earlier or later from run to run; going on as soon as the last one was in made every
# later step of the flight a tick early or late, and a lockstep run not reproducible. The
# answers take 0.1-0.2 s: every batch is given this long, and then looked at.
PARAM_ANSWER_S = 0.5


class ParamClient(Protocol):
    param_values: dict[str, float]
    flight_custom_version: bytes | None

    def command(self, cmd: int, *p: float, timeout: float = 10.0) -> CommandAck: ...

    def wait(self, cond, timeout_s: float, at_least_s: float = 0.0) -> bool: ...

    def request_param(self, name: str) -> None: ...

    def set_param(self, name: str, value: float) -> None: ...


class ParamCheck:
    """`names`: every name a parameter has had (ArduPilot's renames by default); parameters
    in `never_write` are only checked (a PX4 board's SYS_HITL takes effect at its boot);
    those in `may_lack` may be missing (the switch of a module a build may not have)."""

    def __init__(
        self,
        client: ParamClient,
        required: dict[str, float],
        write: bool,
        names=names_of,
        never_write: dict[str, str] | None = None,
        may_lack: frozenset[str] = frozenset(),
    ):
        self.client, self.required, self.write = client, required, write
        self.names_of = names
        self.never_write = never_write or {}  # name -> what to do instead
        self.may_lack = may_lack

    def not_an_ardupilot(self, timeout_s: float) -> str | None:
        """Why the vehicle is not checked (tetherlab's own autopilot, one without
        GUID_OPTIONS), or None: an ArduCopter."""
        c = self.client
        # ArduCopter answers this too (its git hash); asked first, it spares tetherlab's own
        # autopilot the wait for parameters it does not have
        c.flight_custom_version = None
        c.command(
            ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout=timeout_s
        )
        c.wait(lambda: c.flight_custom_version is not None, 1.0)
        if c.flight_custom_version == BUILTIN_FLIGHT_CUSTOM_VERSION:
            return "tetherlab's built-in autopilot"
        self.read(["GUID_OPTIONS"], timeout_s)
        if "GUID_OPTIONS" not in c.param_values:
            return "no GUID_OPTIONS: not an ArduCopter"
        return None

    def read(self, names: list[str], timeout_s: float, batch: int = 8) -> None:
        """PARAM_REQUEST_READ of each name, a few at a time (ArduPilot queues a few requests
        and drops the rest), each batch waited for until it has answered or `timeout_s`
        has passed (a name this build does not know gets no answer); unanswered names are
        asked once more."""
        values = self.client.param_values
        for name in names:
            values.pop(name, None)
        for attempt in range(2):
            left = [n for n in names if n not in values]
            for k in range(0, len(left), batch):
                part = left[k : k + batch]
                for name in part:
                    self.client.request_param(name)
                wait = timeout_s if attempt == 0 else timeout_s / 5
                self.client.wait(
                    lambda p=part: all(n in values for n in p), wait, at_least_s=PARAM_ANSWER_S
                )

    def compare(self, timeout_s: float) -> tuple[int, list[str], list[str]]:
        """(parameters checked, those written, the problems left: each missing or different
        one, as a sentence)."""
        values = self.client.param_values
        names = {canon: self.names_of(canon) for canon in self.required}
        self.read([n for ns in names.values() for n in ns], timeout_s)
        found = {canon: next((n for n in ns if n in values), None) for canon, ns in names.items()}
        missing = [c for c, n in found.items() if n is None and c not in self.may_lack]
        differ = {
            n: (values[n], self.required[c])
            for c, n in found.items()
            if n is not None and not same_value(self.required[c], values[n])
        }
        written = []
        writable = {n: v for n, v in differ.items() if n not in self.never_write}
        if writable and self.write:
            for name, (_, want) in writable.items():
                values.pop(name, None)
                self.client.set_param(name, want)
            self.client.wait(
                lambda: all(
                    n in values and same_value(w, values[n]) for n, (_, w) in writable.items()
                ),
                timeout_s,
            )
            written = sorted(writable)
            differ = {
                n: (values.get(n, float("nan")), w) if n in writable else (got, w)
                for n, (got, w) in differ.items()
                if n not in writable or not same_value(w, values.get(n, float("nan")))
            }
        problems = [" or ".join(names[c]) + ": no such parameter" for c in missing]
        problems += [
            f"{n} = {got:g}, the run needs {want:g}"
            + (f" ({self.never_write[n]})" if n in self.never_write else "")
            for n, (got, want) in differ.items()
        ]
        return len(found), written, problems
