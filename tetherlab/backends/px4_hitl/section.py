"""The scenario's [px4_hitl] section: PX4 boards in HITL on serial links (`tetherlab run
--realtime --autopilot px4-hitl:DEVICE[@BAUD],...`), assembled into the scenario's schema by
config.scenario_model."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from ...scenario.fields import Duration, Latency, _Strict

Baud = Annotated[int, Field(ge=1200, le=12_000_000)]
Port = Annotated[int, Field(ge=0, le=65535)]


class Px4HitlSection(_Strict):
    """PX4 boards in HITL mode (SYS_HITL = 1), one per UAV on a serial link (a Pixhawk's USB
    or telemetry port), flying the world's tethered physics (backends/px4_hitl/). The PX4
    protocol and the barometer are the PX4 SITL backend's ([px4]: baro_*, gnss_profile,
    params)."""

    # UAV I's board: "DEVICE[@BAUD]" in UAV order (what --autopilot px4-hitl: gives)
    devices: list[str] = []
    baud: Baud = 921_600  # a device without @BAUD
    # HIL_SENSOR a second (the world's control rate): PX4's IMU rate with a simulator,
    # 250 Hz, as PX4 SITL's; it must divide [px4] physics_rate_hz
    sensor_rate_hz: Annotated[int, Field(ge=50, le=1000)] = 250
    # what the board sends back: PX4 streams HIL_ACTUATOR_CONTROLS at 200 Hz on a link in
    # HIL mode (PX4's mavlink module, Mavlink::set_hil_enabled); for the budget
    actuator_rate_hz: Annotated[float, Field(gt=0, le=2000)] = 200.0
    # The rest of the board's MAVLink on the same link (its telemetry streams), for the
    # budget: chosen (a PX4 link's stream rates depend on its mode and MAV_x_RATE; the run
    # measures what came and reports it)
    board_stream_bytes_s: Annotated[float, Field(ge=0, le=1e6)] = 20_000.0
    # of a direction's bytes a second, what the streams may take: chosen (a serial link kept
    # below its capacity leaves room for bursts: parameter lists, mission uploads)
    usable_share: Annotated[float, Field(gt=0, le=1)] = 0.8
    # a frame flown on actuator outputs older than this is late (reported): chosen, three
    # sensor periods at 250 Hz
    late_after_s: Latency = 0.012
    # no actuator output for this long from a board that had answered: it stopped, and the
    # run fails naming it: chosen (a USB link's hiccup is tens of ms)
    board_timeout_s: Duration = 1.0
    # The agents reach their boards through the world, which routes every MAVLink message
    # of the board's link that is not the simulator's to UAV I's agent on udp
    # agent_port_base + I - 1 (the agent listens there: PX4's offboard convention), and back
    agent_port_base: Port = 14540
    # ... and to a ground station (QGroundControl listens on 14550) on udp 127.0.0.1:gcs_port,
    # every board's messages (their system ids tell them apart); 0: none
    gcs_port: Port = 14550
    # Or each agent on a port of its board's own, as a companion computer on TELEM2: UAV I's
    # MAVLink URL in UAV order (pymavlink's: "/dev/ttyUSB0,921600", "udpin:0.0.0.0:14540");
    # the world then routes nothing to the agents. Empty: through the world, as above
    agent_mavlink: list[str] = []


def parse_device(spec: str, default_baud: int) -> tuple[str, int]:
    """'DEVICE[@BAUD]' -> (device, baud); ValueError naming what is wrong."""
    dev, sep, baud = spec.partition("@")
    if not dev:
        raise ValueError(f"{spec!r}: no device")
    if not sep:
        return dev, default_baud
    if not baud.isdigit() or int(baud) <= 0:
        raise ValueError(f"{spec!r}: the baud rate {baud!r} is not a positive whole number")
    return dev, int(baud)
