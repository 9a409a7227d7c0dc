"""A HITL serial link's budget: what the configured rates need of each direction of the link
against what its baud rate carries. Pure arithmetic, no I/O.

A UART sends 10 bits a byte (8N1: a start bit, 8 data bits, a stop bit), so B baud carry
B / 10 bytes a second each way (921600 baud: 92160 B/s); a USB CDC-ACM link (a Pixhawk's USB
port) is not limited by its nominal baud, but the board's MAVLink module limits itself to
its link's configured data rate, so the same sum is the one to make. A message costs its
MAVLink 2 frame at full length (10 header bytes, the payload, 2 checksum bytes): MAVLink 2
trims trailing zero bytes of a payload, so a frame is at most this long.
"""

from __future__ import annotations

from dataclasses import dataclass

UART_BITS_PER_BYTE = 10  # 8N1
MAVLINK2_OVERHEAD_BYTES = 12  # header 10, checksum 2 (unsigned)

TO_BOARD = "to the board"
FROM_BOARD = "from the board"


def frame_bytes(message_class) -> int:
    """The longest MAVLink 2 frame of a pymavlink message class (its payload untrimmed)."""
    return message_class.unpacker.size + MAVLINK2_OVERHEAD_BYTES


@dataclass(frozen=True)
class Stream:
    """One stream on the link: `rate_hz` messages a second of `bytes_each`, one direction
    (or, with `rate_hz` None, an allowance of `bytes_each` bytes a second); `key` is the
    setting that sets its rate (named when the budget does not fit)."""

    name: str
    direction: str
    rate_hz: float | None
    bytes_each: int
    key: str | None  # None: no setting moves it

    @property
    def bytes_s(self) -> float:
        return self.bytes_each if self.rate_hz is None else self.rate_hz * self.bytes_each

    @property
    def text(self) -> str:
        if self.rate_hz is None:
            return f"{self.name} {self.bytes_s / 1000:.1f} kB/s (allowed for)"
        return (
            f"{self.name} {self.rate_hz:g} Hz x {self.bytes_each} B = "
            f"{self.bytes_s / 1000:.1f} kB/s"
        )


@dataclass(frozen=True)
class LinkBudget:
    baud: int
    usable_share: float  # of the link's bytes a second that the streams may take
    streams: tuple[Stream, ...]

    @property
    def capacity_bytes_s(self) -> float:
        return self.baud / UART_BITS_PER_BYTE

    def need_bytes_s(self, direction: str) -> float:
        return sum(s.bytes_s for s in self.streams if s.direction == direction)

    def share(self, direction: str) -> float:
        return self.need_bytes_s(direction) / self.capacity_bytes_s

    def over(self) -> list[str]:
        """The directions whose streams need more than the usable share."""
        return [d for d in (TO_BOARD, FROM_BOARD) if self.share(d) > self.usable_share]

    def lines(self) -> list[str]:
        """The budget as printed at start: each direction's need against the link."""
        cap = self.capacity_bytes_s
        out = [f"{self.baud} baud: {cap / 1000:.1f} kB/s each way (8N1)"]
        for d in (TO_BOARD, FROM_BOARD):
            parts = ", ".join(s.text for s in self.streams if s.direction == d)
            out.append(
                f"{d}: {self.need_bytes_s(d) / 1000:.1f} kB/s ({self.share(d):.0%} of the link; "
                f"at most {self.usable_share:.0%}): {parts}"
            )
        return out

    def refusal(self) -> str | None:
        """Why the configuration does not fit, naming the rates to lower; None if it does."""
        over = self.over()
        if not over:
            return None
        parts = []
        for d in over:
            mine = [s for s in self.streams if s.direction == d and s.key]
            big = sorted(mine, key=lambda s: -s.bytes_s)
            keys = ", ".join(f"{s.key} ({s.name} {s.bytes_s / 1000:.1f} kB/s)" for s in big)
            parts.append(
                f"{d} the streams need {self.need_bytes_s(d) / 1000:.1f} kB/s, "
                f"{self.share(d):.0%} of {self.capacity_bytes_s / 1000:.1f} kB/s at "
                f"{self.baud} baud (at most {self.usable_share:.0%}); lower {keys}, or raise "
                "the baud rate"
            )
        return "; ".join(parts)


def hitl_budget(
    *,
    baud: int,
    usable_share: float,
    sensor_rate_hz: float,
    gnss_rate_hz: float,
    actuator_rate_hz: float,
    agent_rate_hz: float,
    board_stream_bytes_s: float,
) -> LinkBudget:
    """The streams of one board's link in a HITL run: the world's sensors, the board's
    actuator outputs, the agent's setpoints (routed over the same link) and an allowance for
    the rest of what the board's MAVLink sends on it (its telemetry)."""
    from ...mavlink import mavlink2 as ml  # pymavlink: only where a budget is made

    s = (
        Stream(
            "HIL_SENSOR",
            TO_BOARD,
            sensor_rate_hz,
            frame_bytes(ml.MAVLink_hil_sensor_message),
            "px4_hitl.sensor_rate_hz",
        ),
        Stream(
            "HIL_GPS",
            TO_BOARD,
            gnss_rate_hz,
            frame_bytes(ml.MAVLink_hil_gps_message),
            "the GNSS receiver profile's rate_hz",
        ),
        Stream(
            "setpoints",
            TO_BOARD,
            agent_rate_hz,
            frame_bytes(ml.MAVLink_set_position_target_local_ned_message),
            "agent.rate_hz",
        ),
        Stream(
            "HEARTBEAT",
            TO_BOARD,
            1.0 if agent_rate_hz else 0.0,  # the agent's, 1 Hz (the world sends none)
            frame_bytes(ml.MAVLink_heartbeat_message),
            None,
        ),
        Stream(
            "HIL_ACTUATOR_CONTROLS",
            FROM_BOARD,
            actuator_rate_hz,
            frame_bytes(ml.MAVLink_hil_actuator_controls_message),
            "px4_hitl.actuator_rate_hz",
        ),
        Stream(
            "the board's other MAVLink",
            FROM_BOARD,
            None,
            round(board_stream_bytes_s),
            "px4_hitl.board_stream_bytes_s (the board's own stream rates)",
        ),
    )
    return LinkBudget(baud, usable_share, s)
