"""The built-in autopilot as a vehicle: real processes (world + autopilot via `tetherlab
sitl`), real MAVLink over TCP, pymavlink and MAVSDK as clients."""

import math
import time

import numpy as np
import pytest
from mav import Companion, arm_when_ready, mavsdk_vehicle, ml, until
from procs import free_port, scenario, tetherlab

SPEEDUP = 3.0
FAST = 8.0  # for flights no client closes a loop around: one UAV keeps up easily


def sitl_config(tmp_path, dialect="ardupilot", extra="", name="single.toml", **bus):
    """single.toml on ports of its own; `bus`: scenario()'s bus_extra and proto."""
    port = free_port()
    path, _ = scenario(tmp_path, extra, base="single.toml", name=name, **bus)
    text = path.read_text() + f'\n[autopilot]\ndialect = "{dialect}"\ntcp_base_port = {port}\n'
    path.write_text(text)
    return path, port


def start_sitl(path, speedup=SPEEDUP):
    """`tetherlab sitl` with each process's output kept beside the scenario (read on failure)."""
    return tetherlab("sitl", path, "--speedup", speedup, "--logs", path.parent / "logs")


def test_pymavlink_companion_flow(tmp_path):
    path, port = sitl_config(tmp_path)
    with start_sitl(path) as sitl:
        info = sitl.json_line("READY ")
        assert info["uavs"][0]["mavlink"] == f"tcp:127.0.0.1:{port}"
        c = Companion(f"tcp:127.0.0.1:{port}")
        assert c.hb.autopilot == ml.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert c.hb.type == ml.MAV_TYPE_QUADROTOR
        assert c.command(ml.MAV_CMD_DO_SET_MODE, 1, 4) == ml.MAV_RESULT_ACCEPTED  # GUIDED
        assert c.wait(lambda h: h.custom_mode == 4, ["HEARTBEAT"], 20)
        assert c.arm() == ml.MAV_RESULT_ACCEPTED
        assert c.wait(lambda h: h.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED, ["HEARTBEAT"])
        assert c.command(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.2) == 0
        home = c.wait(lambda m: True, ["HOME_POSITION"], 30)
        up = c.wait(lambda p: abs(-p.z - (-home.z + 1.2)) < 0.1, ["LOCAL_POSITION_NED"], 60)
        assert up is not None, c.texts
        # position targets (NED, the world origin)
        for n, e, d in ((1.0, 0.5, -1.5), (-0.5, 1.0, -1.0)):
            c.position_target(n, e, d)
            got = c.wait(
                lambda p, n=n, e=e, d=d: math.dist((p.x, p.y, p.z), (n, e, d)) < 0.1,
                ["LOCAL_POSITION_NED"],
                60,
            )
            assert got is not None, (n, e, d, c.texts)
        # acceleration targets: the client closes a PD loop on the reported position
        goal = np.array([0.5, -0.5, -1.3])
        reached = False
        limit = time.monotonic() + 90
        while time.monotonic() < limit:
            p = c.recv(["LOCAL_POSITION_NED"], 5)
            if p is None:
                continue
            pos, vel = np.array([p.x, p.y, p.z]), np.array([p.vx, p.vy, p.vz])
            if np.linalg.norm(pos - goal) < 0.1 and np.linalg.norm(vel) < 0.2:
                reached = True
                break
            acc = 1.5 * (goal - pos) - 2.0 * vel
            c.accel_target(*acc)
        assert reached, c.texts
        # land and disarm
        assert c.command(ml.MAV_CMD_NAV_LAND) == ml.MAV_RESULT_ACCEPTED
        disarmed = c.wait(
            lambda h: not h.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED, ["HEARTBEAT"], 90
        )
        assert disarmed is not None, c.texts
        state = c.wait(lambda s: True, ["EXTENDED_SYS_STATE"], 10)
        assert state.landed_state == ml.MAV_LANDED_STATE_ON_GROUND
        c.close()


async def _mavsdk_flight(port: int, dialect: str) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.telemetry import FlightMode, LandedState

    out = {}
    async with mavsdk_vehicle(port) as system:
        out["autopilot_type"] = int(await system.autopilot_type())
        act, tel, off = ActionAsync(system), TelemetryAsync(system), OffboardAsync(system)

        async def position_ok():
            p = await tel.position()
            return p if math.isfinite(p.latitude_deg) else None

        out["position"] = await until(position_ok)

        assert await arm_when_ready(act)
        assert await until(tel.armed, 10)
        await act.set_takeoff_altitude(1.5)
        await act.takeoff()

        async def high():
            return (await tel.position()).relative_altitude_m > 1.4

        out["took_off"] = bool(await until(high))
        # offboard without a setpoint is refused by MAVSDK itself; with one it starts
        try:
            await off.start()
            out["offboard_without_setpoint"] = "started"
        except OffboardError as err:
            out["offboard_without_setpoint"] = str(err)
        await off.set_position_ned(PositionNedYaw(1.0, 0.5, -2.0, 0.0))
        await off.start()

        async def there():
            p = (await tel.position_velocity_ned()).position
            return math.dist((p.north_m, p.east_m, p.down_m), (1.0, 0.5, -2.0)) < 0.1

        out["offboard_reached"] = bool(await until(there))
        out["offboard_mode"] = FlightMode(int(await tel.flight_mode())).name
        await off.stop()
        await act.land()

        async def disarmed():
            return not await tel.armed()

        out["disarmed"] = bool(await until(disarmed, 90))

        async def on_ground():
            # EXTENDED_SYS_STATE comes at 1 Hz of its own: the landed state may follow the
            # disarming HEARTBEAT by a message
            state = LandedState(int(await tel.landed_state())).name
            return state if state == "ON_GROUND" else None

        out["landed_state"] = await until(on_ground, 5)
    return out


@pytest.mark.parametrize("dialect", ["ardupilot", "px4"])
def test_mavsdk_flies_both_dialects(tmp_path, dialect):
    import asyncio

    path, port = sitl_config(tmp_path, dialect)
    with start_sitl(path, speedup=FAST) as sitl:
        sitl.json_line("READY ")
        out = asyncio.run(_mavsdk_flight(port, dialect))
    # MAVSDK's Autopilot enum: 1 PX4, 2 ArduPilot
    assert out["autopilot_type"] == (2 if dialect == "ardupilot" else 1)
    p = out["position"]
    assert p.latitude_deg == pytest.approx(-35.363261, abs=1e-4)
    assert p.longitude_deg == pytest.approx(149.165230, abs=1e-4)
    assert out["took_off"] and out["offboard_reached"] and out["disarmed"]
    assert "NO_SETPOINT_SET" in out["offboard_without_setpoint"]
    assert out["offboard_mode"] == "OFFBOARD"  # PX4 OFFBOARD, or ArduPilot GUIDED
    assert out["landed_state"] == "ON_GROUND"


def test_the_autopilot_as_a_process_of_its_own_still_flies(tmp_path):
    """`tetherlab run` and `sitl` step the built-in autopilots inside the world's process;
    `tetherlab autopilot` is the same vehicle in a process of its own, talking Zenoh to the
    world (another host, a hardware-in-the-loop rig): it takes off as before, here on a
    secured bus (its role's certificate, the access policy: docs/bus.md). In lockstep: the
    world waits for its every answer, so a busy machine slows the flight, not its control
    (in realtime at 3x, on a machine running a second suite, its answers came too late to
    climb: 3 failures in 3 runs, at this test's code of before today too)."""
    from tetherlab.bus.access import roles_for
    from tetherlab.bus.certs import make_certs

    make_certs(tmp_path / "certs", roles_for(1))
    path, port = sitl_config(tmp_path, bus_extra=f'certs_dir = "{tmp_path / "certs"}"', proto="tls")
    world_args = ["world", path, "--lockstep", "--duration", 600]
    with tetherlab(*world_args) as world:
        world.json_line("READY ")
        with tetherlab("autopilot", path, "--id", 1) as ap:
            assert ap.json_line("READY ")["mavlink"] == f"tcp:127.0.0.1:{port}"
            c = Companion(f"tcp:127.0.0.1:{port}")
            assert c.command(ml.MAV_CMD_DO_SET_MODE, 1, 4) == ml.MAV_RESULT_ACCEPTED
            assert c.wait(lambda h: h.custom_mode == 4, ["HEARTBEAT"], 20)
            assert c.arm() == ml.MAV_RESULT_ACCEPTED
            assert c.command(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.2) == 0
            home = c.wait(lambda m: True, ["HOME_POSITION"], 30)
            up = c.wait(lambda p: abs(-p.z - (-home.z + 1.2)) < 0.1, ["LOCAL_POSITION_NED"], 60)
            assert up is not None, c.texts
            c.close()
