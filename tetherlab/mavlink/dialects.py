"""MAVLink dialect differences between ArduPilot Copter and PX4, in one place.

The autopilot serves one of them; a MAVLink client (the agent) talks to either through
these tables. Modes are named by what they do (GUIDED-like offboard control, hold, land...).
"""

from __future__ import annotations

from collections.abc import Callable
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


def _ardupilot_mode(behaviour: str) -> int:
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


def _px4_mode(behaviour: str) -> int:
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


def _ardupilot_mode_name(custom_mode: int) -> str:
    return next((k for k, v in COPTER_MODES.items() if v == custom_mode), f"MODE{custom_mode}")


def _px4_mode_name(custom_mode: int) -> str:
    main, sub = px4_split(custom_mode)
    mn = next((k for k, v in PX4_MAIN.items() if v == main), f"MAIN{main}")
    if mn == "AUTO":
        return "AUTO." + next((k for k, v in PX4_AUTO_SUB.items() if v == sub), str(sub))
    return mn


@dataclass(frozen=True, eq=False)
class Dialect:
    """One firmware's MAVLink, and how a client flies it: every ArduPilot/PX4 difference the
    agent and the built-in autopilot act on is a field here, so neither asks which it is."""

    name: str  # "ardupilot" or "px4"
    autopilot: int  # HEARTBEAT.autopilot
    modes: dict  # behaviour -> custom_mode
    # custom modes that fly as "hold" beside the hold behaviour's own (ArduCopter's POSHOLD and
    # BRAKE); PX4's are by main mode alone (POSCTL, ALTCTL), any sub mode
    also_hold: frozenset
    also_hold_mains: frozenset
    mode_name: Callable[[int], str]
    # MAV_CMD_DO_SET_MODE's params 2 and 3: the custom mode whole (ArduPilot), or PX4's main
    # and sub mode
    mode_split: bool
    # PX4 leaves OFFBOARD (or refuses it) without a stream of setpoints: the agent sends its
    # last target again at every tick, and starts the stream before asking for the mode
    streams_setpoints: bool
    # ArduCopter takes off in GUIDED on MAV_CMD_NAV_TAKEOFF (param 7: the altitude above
    # home); PX4 in OFFBOARD climbs to a position target (param 7 of its take-off command: AMSL)
    takeoff_by_command: bool
    takeoff_alt_amsl: bool
    # ArduCopter's parameters the agents' acceleration targets depend on are checked by name
    # (profiles/ardupilot/*.parm); another firmware's are not
    checks_parameters: bool
    # PX4 sends an integer parameter's bytes in PARAM_VALUE's float (MAVLink's
    # PARAM_ENCODE_BYTEWISE); ArduPilot sends its value as a float (PARAM_ENCODE_C_CAST)
    param_bytewise: bool
    # The built-in autopilot's flight, as the firmware flies it:
    boot_behaviour: str  # its mode at boot
    # the take-off's altitude when the command gives none: (parameter, its units per metre)
    takeoff_alt_param: tuple[str, float]
    # ArduPilot's mission item 0 is home (a ground station uploads it, AUTO skips it); PX4's
    # is the first to fly
    mission_item0_is_home: bool
    # PX4 OFFBOARD, on the ground, takes off to a position target above the vehicle
    offboard_takes_off: bool
    # ArduCopter's DO_REPOSITION flies in GUIDED (offboard); PX4's holds there (AUTO.LOITER)
    reposition_in_offboard: bool
    # ArduCopter's attitude target thrust is a climb-rate demand (0.5 holds, GUID_OPTIONS bit
    # 3 clear); PX4's the normalised thrust
    thrust_is_climb_rate: bool
    # AUTOPILOT_VERSION.flight_sw_version the built-in autopilot reports in this dialect
    flight_sw_version: int

    def custom_mode(self, behaviour: str) -> int:
        return self.modes[behaviour]

    def behaviour(self, custom_mode: int) -> str | None:
        """The behaviour a custom_mode selects, or None if this autopilot does not fly it.
        (ArduCopter's take-off is GUIDED's: the mode means offboard.)"""
        for b in BEHAVIOURS:
            if self.modes[b] == custom_mode and not (b == "takeoff" and self.takeoff_by_command):
                return b
        if custom_mode in self.also_hold or px4_split(custom_mode)[0] in self.also_hold_mains:
            return "hold"
        return None

    def do_set_mode_params(self, behaviour: str) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE params 1-3 that select `behaviour`."""
        cm = self.custom_mode(behaviour)
        if not self.mode_split:
            return 1.0, float(cm), 0.0
        main, sub = px4_split(cm)
        return 1.0, float(main), float(sub)

    def custom_mode_from_command(self, p2: float, p3: float) -> int:
        i = lambda x: int(x) if x == x and abs(x) < 2**31 else 0  # noqa: E731 (NaN -> 0)
        return px4_custom_mode(i(p2), i(p3)) if self.mode_split else i(p2)


def _version(major: int, minor: int, patch: int) -> int:
    return (major << 24) | (minor << 16) | (patch << 8) | 255  # 255: a release


ARDUPILOT = Dialect(
    "ardupilot",
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes={b: _ardupilot_mode(b) for b in BEHAVIOURS},
    also_hold=frozenset({COPTER_MODES["POSHOLD"], COPTER_MODES["BRAKE"]}),
    also_hold_mains=frozenset(),
    mode_name=_ardupilot_mode_name,
    mode_split=False,
    streams_setpoints=False,
    takeoff_by_command=True,
    takeoff_alt_amsl=False,
    checks_parameters=True,
    param_bytewise=False,
    boot_behaviour="stabilize",
    takeoff_alt_param=("PILOT_TKOFF_ALT", 100.0),  # cm
    mission_item0_is_home=True,
    offboard_takes_off=False,
    reposition_in_offboard=True,
    thrust_is_climb_rate=True,
    flight_sw_version=_version(4, 5, 0),
)
PX4 = Dialect(
    "px4",
    MAV_AUTOPILOT_PX4,
    modes={b: _px4_mode(b) for b in BEHAVIOURS},
    also_hold=frozenset(),
    also_hold_mains=frozenset({PX4_MAIN["POSCTL"], PX4_MAIN["ALTCTL"]}),
    mode_name=_px4_mode_name,
    mode_split=True,
    streams_setpoints=True,
    takeoff_by_command=False,
    takeoff_alt_amsl=True,
    checks_parameters=False,
    param_bytewise=True,
    boot_behaviour="hold",
    takeoff_alt_param=("MIS_TAKEOFF_ALT", 1.0),
    mission_item0_is_home=False,
    offboard_takes_off=True,
    reposition_in_offboard=False,
    thrust_is_climb_rate=False,
    flight_sw_version=_version(1, 15, 0),
)
DIALECTS = {"ardupilot": ARDUPILOT, "px4": PX4}


def dialect_of_heartbeat(autopilot: int) -> Dialect:
    return PX4 if autopilot == MAV_AUTOPILOT_PX4 else ARDUPILOT
