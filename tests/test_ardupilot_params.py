"""ArduCopter parameter names across versions (tetherlab/backends/ardupilot/params.py) and the
parameter files shipped for SITL."""

import pytest

from tetherlab.backends.ardupilot.params import (
    ParamFileError,
    canonical,
    defaults_text,
    names_of,
    read_parm,
)
from tetherlab.mavlink import mavlink2 as ml
from tetherlab.mavlink.ack import CommandAck
from tetherlab.scenario import PROFILE_DIR


def test_renamed_parameters_map_both_ways():
    assert canonical("SYSID_THISMAV") == "MAV_SYSID" and canonical("MAV_SYSID") == "MAV_SYSID"
    assert canonical("SR1_POSITION") == "MAV2_POSITION"  # serial channel 1 = MAVLink port 2
    assert canonical("SR0_EXTRA1") == "MAV1_EXTRA1"
    assert names_of("MAV2_EXT_STAT") == ("MAV2_EXT_STAT", "SR1_EXT_STAT")
    assert names_of("SR1_EXT_STAT") == ("MAV2_EXT_STAT", "SR1_EXT_STAT")
    assert names_of("MAV_SYSID") == ("MAV_SYSID", "SYSID_THISMAV")
    assert names_of("GUID_OPTIONS") == ("GUID_OPTIONS",)


def test_defaults_for_sitl_carry_every_name_of_a_renamed_parameter(tmp_path):
    text = defaults_text({"MAV2_POSITION": 10.0, "PSC_JERK_XY": 20.0, "MOT_THST_HOVER": 0.572})
    assert text.splitlines() == [
        "MAV2_POSITION 10",
        "SR1_POSITION 10",
        "PSC_JERK_XY 20",
        "MOT_THST_HOVER 0.572",
    ]
    path = tmp_path / "defaults.parm"
    path.write_text(text)
    # read back by today's names: one entry per parameter
    assert read_parm(path) == {"MAV2_POSITION": 10.0, "PSC_JERK_XY": 20.0, "MOT_THST_HOVER": 0.572}


@pytest.mark.parametrize(
    ("line", "what"),
    [
        ("GUID_OPTIONS", "expected NAME VALUE"),
        ("GUID_OPTIONS forty", "'forty' is not a number"),
        ("GUID_OPTIONS nan", "'nan' is not finite"),
        ("guid_options 48", "expected NAME VALUE"),
        ("A_NAME_LONGER_THAN_16 1", "expected NAME VALUE"),
    ],
)
def test_a_bad_parameter_file_names_file_line_and_value(tmp_path, line, what):
    path = tmp_path / "bad.parm"
    path.write_text(f"# comment\nFRAME_CLASS 1\n{line}\n")
    with pytest.raises(ParamFileError, match=f"bad.parm:3: .*{what}"):
        read_parm(path)


@pytest.mark.parametrize("name", ["sim", "qdrone", "m210", "guided"])
def test_shipped_files_use_today_s_names_and_no_removed_parameter(name):
    params = read_parm(PROFILE_DIR / "ardupilot" / f"{name}.parm")
    assert all(canonical(p) == p for p in params)
    assert "PSC_ACC_XY_FILT" not in params  # removed from ArduPilot in 2021
    assert "MAV_SYSID" not in params  # the system id is SITL's --sysid I
    if name != "guided":  # the GUIDED set is part of every profile's file, with its values
        guided = read_parm(PROFILE_DIR / "ardupilot" / "guided.parm")
        assert {k: params[k] for k in guided} == guided


class _Copter:
    """A 2023 ArduCopter's parameter store as the check meets it over MAVLink: it answers a
    read of a name it knows (its old names: SYSID_THISMAV, SR1_*), not of one it does not,
    and takes a set. (A fake inside a unit test; the real one is test_ardupilot_sitl.py's.)"""

    def __init__(self, store, version=b"4c2f8a1b"):
        self.store, self.version = dict(store), version
        self.param_values: dict[str, float] = {}
        self.flight_custom_version = None
        self.sets: list[str] = []

    def command(self, cmd, *p, timeout=10.0):
        self.flight_custom_version = self.version
        return CommandAck(cmd, ml.MAV_RESULT_ACCEPTED)

    def wait(self, cond, timeout_s, at_least_s=0.0):
        return cond()

    def request_param(self, name):
        if name in self.store:
            self.param_values[name] = self.store[name]

    def set_param(self, name, value):
        self.sets.append(name)
        self.store[name] = value
        self.param_values[name] = value


def test_the_parameter_check_names_what_is_missing_or_differs_under_the_vehicle_s_names():
    from tetherlab.backends.ardupilot.param_check import ParamCheck
    from tetherlab.mavlink.dialects import BUILTIN_FLIGHT_CUSTOM_VERSION

    need = {"GUID_OPTIONS": 48.0, "MAV_SYSID": 2.0, "MAV2_POSITION": 10.0, "PSC_JERK_XY": 20.0}
    copter = _Copter({"GUID_OPTIONS": 48.0, "SYSID_THISMAV": 3.0, "SR1_POSITION": 10.0})
    check = ParamCheck(copter, need, write=False)
    assert check.not_an_ardupilot(5.0) is None
    checked, written, problems = check.compare(5.0)
    assert (checked, written) == (4, [])
    assert problems == [
        "PSC_JERK_XY: no such parameter",
        "SYSID_THISMAV = 3, the run needs 2",  # read, and named, under the name it has
    ]
    # told to write: the one that differs is set (under its name), the missing one stays
    checked, written, problems = ParamCheck(copter, need, write=True).compare(5.0)
    assert written == ["SYSID_THISMAV"] and copter.store["SYSID_THISMAV"] == 2.0
    assert problems == ["PSC_JERK_XY: no such parameter"]
    # not checked: tetherlab's own autopilot (its build id says so), a vehicle with no
    # GUID_OPTIONS
    own = _Copter({"GUID_OPTIONS": 0.0}, version=BUILTIN_FLIGHT_CUSTOM_VERSION)
    assert ParamCheck(own, need, False).not_an_ardupilot(5.0) == "tetherlab's built-in autopilot"
    other = ParamCheck(_Copter({}), need, False).not_an_ardupilot(5.0)
    assert other == "no GUID_OPTIONS: not an ArduCopter"


def test_a_px4_board_s_check_writes_what_takes_effect_and_names_what_needs_a_reboot():
    """PX4's names are its own (no ArduPilot renames: MAV_SYS_ID is no SR parameter); a
    parameter PX4 takes at boot is named with what to do, never written."""
    from tetherlab.backends.ardupilot.param_check import ParamCheck

    board = _Copter({"SYS_HITL": 0.0, "COM_RC_IN_MODE": 0.0, "MAV_SYS_ID": 1.0})
    need = {"SYS_HITL": 1.0, "COM_RC_IN_MODE": 4.0, "MAV_SYS_ID": 1.0, "IMU_GYRO_FFT_EN": 0.0}
    need["HIL_ACT_FUNC1"] = 101.0
    check = ParamCheck(
        board,
        need,
        write=True,
        names=lambda n: (n,),
        never_write={"SYS_HITL": "reboot it"},
        # this board has no FFT module and no HIL outputs (a SITL build): fine
        may_lack=frozenset({"IMU_GYRO_FFT_EN", "HIL_ACT_FUNC1"}),
    )
    checked, written, problems = check.compare(5.0)
    assert (checked, written) == (5, ["COM_RC_IN_MODE"]) and board.sets == ["COM_RC_IN_MODE"]
    assert problems == ["SYS_HITL = 0, the run needs 1 (reboot it)"]
    # one it may lack but has is checked all the same
    board.store["HIL_ACT_FUNC1"] = 0.0
    _, _, problems = ParamCheck(
        board, need, write=False, names=lambda n: (n,), may_lack=frozenset({"HIL_ACT_FUNC1"})
    ).compare(5.0)
    assert "HIL_ACT_FUNC1 = 0, the run needs 101" in problems
