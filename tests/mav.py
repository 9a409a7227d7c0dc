"""A small pymavlink companion for tests: commands with their ACKs, waits on telemetry."""

from __future__ import annotations

import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

ml = mavutil.mavlink


class Companion:
    def __init__(self, url: str, sysid: int = 1, timeout: float = 60.0, **kw):
        self.m = mavutil.mavlink_connection(url, source_system=245, source_component=190, **kw)
        if hasattr(self.m, "handle_eof"):
            self.m.handle_eof = self._peer_gone  # pymavlink would print and spin on EOF
        self.sysid = sysid
        self.hb = self.m.wait_heartbeat(timeout=timeout)
        if self.hb is None:
            raise TimeoutError(f"no HEARTBEAT on {url}")
        self.texts: list[str] = []

    def _peer_gone(self):
        raise ConnectionError("the autopilot closed the MAVLink connection")

    def recv(self, types, timeout: float = 10.0):
        msg = self.m.recv_match(type=types, blocking=True, timeout=timeout)
        self._collect(msg)
        return msg

    def _collect(self, msg):
        if msg is not None and msg.get_type() == "STATUSTEXT":
            self.texts.append(msg.text)

    def command(self, cmd: int, *params: float, timeout: float = 10.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        limit = time.monotonic() + timeout
        while time.monotonic() < limit:
            msg = self.recv(["COMMAND_ACK", "STATUSTEXT"], timeout=limit - time.monotonic())
            if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
                return msg.result
        return None

    def wait(self, predicate, types, timeout: float = 60.0):
        """The first message of `types` for which predicate(msg) holds (or None)."""
        limit = time.monotonic() + timeout
        while time.monotonic() < limit:
            msg = self.recv(types + ["STATUSTEXT"], timeout=min(5.0, limit - time.monotonic()))
            if msg is not None and msg.get_type() in types and predicate(msg):
                return msg
        return None

    def arm(self, timeout: float = 60.0) -> int | None:
        """Arm, retrying while the pre-arm checks fail (as a GCS does)."""
        limit = time.monotonic() + timeout
        result = None
        while time.monotonic() < limit:
            result = self.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if result == ml.MAV_RESULT_ACCEPTED:
                return result
            self.wait(lambda m: True, ["SYS_STATUS"], timeout=2.0)
        return result

    def position_target(self, n: float, e: float, d: float, vel=None, acc=None, yaw=None):
        mask = 0
        if vel is None:
            mask |= 0b111 << 3
        if acc is None:
            mask |= 0b111 << 6
        if yaw is None:
            mask |= 1 << 10
        mask |= 1 << 11
        v = vel or (0.0, 0.0, 0.0)
        a = acc or (0.0, 0.0, 0.0)
        self.m.mav.set_position_target_local_ned_send(
            0, self.sysid, 1, ml.MAV_FRAME_LOCAL_NED, mask, n, e, d, *v, *a, yaw or 0.0, 0.0
        )

    def accel_target(self, an: float, ae: float, ad: float):
        mask = (0b111 << 0) | (0b111 << 3) | (1 << 10) | (1 << 11)
        self.m.mav.set_position_target_local_ned_send(
            0, self.sysid, 1, ml.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 0, 0, 0, an, ae, ad, 0, 0
        )

    def close(self):
        self.m.close()


async def until(fn, timeout: float = 60.0, every: float = 0.2):
    """The first truthy value of `await fn()`, polled every `every` s (None at the timeout)."""
    import asyncio

    limit = time.monotonic() + timeout
    while time.monotonic() < limit:
        v = await fn()
        if v:
            return v
        await asyncio.sleep(every)
    return None


def mavsdk_vehicle(port: int):
    """MAVSDK (the native 4.x binding) as a ground station on tcp:127.0.0.1:PORT: an async
    context giving the first autopilot it finds."""
    from contextlib import asynccontextmanager

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    @asynccontextmanager
    async def vehicle():
        conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(conf) as sdk:
            await sdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=30)
            assert system is not None, f"no autopilot on tcp:127.0.0.1:{port}"
            yield system

    return vehicle()


async def arm_when_ready(action) -> bool:
    """MAVSDK's arm, retried while the pre-arm checks refuse it (as a GCS does)."""
    from mavsdk.asyncio.plugins.action import ActionError

    async def try_arm():
        try:
            await action.arm()
            return True
        except ActionError:
            return False

    return bool(await until(try_arm, every=1.0))
