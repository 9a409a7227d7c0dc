"""MAVLink dialect differences between ArduPilot Copter and PX4, in one place.

The autopilot serves one of them; a MAVLink client (the agent) talks to either through
these tables. Modes are named by what they do (GUIDED-like offboard control, hold, land...).
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2

# AUTOPILOT_VERSION.flight_custom_version of tetherlab's built-in autopilot. The field holds
# a firmware's own build id (ArduPilot and PX4 put the first 8 characters of their git hash
# there); ours says what it is, so that a client told only a MAVLink URL can tell it from an
# ArduCopter without waiting on parameters it does not have.
BUILTIN_FLIGHT_CUSTOM_VERSION = b"tetherlb"

# ArduPilot Copter custom_mode numbers (ArduCopter/mode.h).
COPTER_MODES = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "POSHOLD": 16,
    "BRAKE": 17,
}

# PX4: custom_mode = main << 16 | sub << 24 (px4_custom_mode.h).
PX4_MAIN = {
    "MANUAL": 1,
    "ALTCTL": 2,
    "POSCTL": 3,
    "AUTO": 4,
    "ACRO": 5,
    "OFFBOARD": 6,
    "STABILIZED": 7,
}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def px4_split(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# Flight behaviours the built-in autopilot implements, and each dialect's name for them.
BEHAVIOURS = ("offboard", "hold", "land", "takeoff", "stabilize", "auto", "rtl")


@dataclass(frozen=True)
class Dialect:
    name: str  # "ardupilot" or "px4"
    autopilot: int  # HEARTBEAT.autopilot

    def custom_mode(self, behaviour: str) -> int:
        if self.name == "ardupilot":
            return COPTER_MODES[
                {
                    "offboard": "GUIDED",
                    "hold": "LOITER",
                    "land": "LAND",
                    "takeoff": "GUIDED",
                    "stabilize": "STABILIZE",
                    "auto": "AUTO",
                    "rtl": "RTL",
                }[behaviour]
            ]
        main, sub = {
            "offboard": ("OFFBOARD", 0),
            "hold": ("AUTO", "LOITER"),
            "land": ("AUTO", "LAND"),
            "takeoff": ("AUTO", "TAKEOFF"),
            "stabilize": ("STABILIZED", 0),
            "auto": ("AUTO", "MISSION"),
            "rtl": ("AUTO", "RTL"),
        }[behaviour]
        return px4_custom_mode(PX4_MAIN[main], PX4_AUTO_SUB[sub] if isinstance(sub, str) else 0)

    def behaviour(self, custom_mode: int) -> str | None:
        """The behaviour a custom_mode selects, or None if this autopilot does not fly it."""
        for b in BEHAVIOURS:
            if self.custom_mode(b) == custom_mode and not (
                self.name == "ardupilot" and b == "takeoff"
            ):
                return b
        if self.name == "ardupilot" and custom_mode in (
            COPTER_MODES["POSHOLD"],
            COPTER_MODES["BRAKE"],
        ):
            return "hold"
        if self.name == "px4":
            main, sub = px4_split(custom_mode)
            if main in (PX4_MAIN["POSCTL"], PX4_MAIN["ALTCTL"]):
                return "hold"
        return None

    def mode_name(self, custom_mode: int) -> str:
        if self.name == "ardupilot":
            for k, v in COPTER_MODES.items():
                if v == custom_mode:
                    return k
            return f"MODE{custom_mode}"
        main, sub = px4_split(custom_mode)
        mn = next((k for k, v in PX4_MAIN.items() if v == main), f"MAIN{main}")
        if mn == "AUTO":
            return "AUTO." + next((k for k, v in PX4_AUTO_SUB.items() if v == sub), str(sub))
        return mn

    def do_set_mode_params(self, behaviour: str) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE params 1-3 that select `behaviour`."""
        cm = self.custom_mode(behaviour)
        if self.name == "ardupilot":
            return 1.0, float(cm), 0.0
        main, sub = px4_split(cm)
        return 1.0, float(main), float(sub)

    def custom_mode_from_command(self, p2: float, p3: float) -> int:
        i = lambda x: int(x) if x == x and abs(x) < 2**31 else 0  # noqa: E731 (NaN -> 0)
        if self.name == "ardupilot":
            return i(p2)
        return px4_custom_mode(i(p2), i(p3))


ARDUPILOT = Dialect("ardupilot", MAV_AUTOPILOT_ARDUPILOTMEGA)
PX4 = Dialect("px4", MAV_AUTOPILOT_PX4)
DIALECTS = {"ardupilot": ARDUPILOT, "px4": PX4}


def dialect_of_heartbeat(autopilot: int) -> Dialect:
    return PX4 if autopilot == MAV_AUTOPILOT_PX4 else ARDUPILOT
