"""The hosted autopilots' standing answers (autopilot/host.py, backends/builtin/driver.py):
a frame on which an autopilot flies its standing setpoint and has nothing else due is
answered by the wrench its control row holds, with no command object made. The world must
fly exactly what the commands would have given."""

import threading
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from tetherlab.autopilot.host import AutopilotHost
from tetherlab.backends.builtin.driver import HostedAutopilots
from tetherlab.bus import messages as m
from tetherlab.runtime.ports import own_run_ports
from tetherlab.scenario import load_config
from tetherlab.world.drivers.commands import CommandDriver
from tetherlab.world.process import World

REPO = Path(__file__).resolve().parents[1]
_START = AutopilotHost.start  # unwrapped: each run below wraps it afresh


def _hover_with_a_client(monkeypatch, standing: bool):
    """The paper's simulation world alone for 1.5 s of sim, its three autopilots hosted,
    holding; a MAVLink client on UAV 2 from the start, so that its telemetry falls due on
    some frames and only UAVs 1 and 3 stand on those. `standing` False: every answer a
    command (the path before the standing answers)."""
    stood: list[int] = []

    def start_(self, session, take, stand=None):
        def counted(rows, frame, wrench):
            stood.append(len(rows))
            stand(rows, frame, wrench)

        _START(self, session, take, counted if standing else None)

    monkeypatch.setattr(AutopilotHost, "start", start_)
    ports = own_run_ports(3, "test-standing")
    cfg = load_config(REPO / "configs" / "simulation.toml", ports)
    sc = cfg.scenario
    world = World(
        cfg,
        duration_s=1.5,
        endpoint=sc.bus.world_endpoint,
        run=sc.bus.run,
        drivers={"hosted": [1, 2, 3]},
    )
    client: list = []

    def ready(_info):  # before the first frame: UAV 2's TCP endpoint is listening
        port = ports["autopilot.tcp_base_port"] + 10
        client.append(mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255))
        # the world steps 1.5 s of sim in tens of ms: it starts once UAV 2 has its client
        # (the accept thread's "peer_open" notifies the world's condition)
        link = next(d for d in world.drivers if d.kind == "hosted").host.aps[2].link
        with world.port.cond:
            assert world.port.cond.wait_for(lambda: link.peers_added > 0, timeout=30.0)

    summary = world.run(ready=ready)
    heard = 0
    conn = client[0]
    conn.port.settimeout(0.2)
    try:
        while conn.recv_match(blocking=True, timeout=0.2) is not None:
            heard += 1
    except OSError:  # the autopilot closed its end
        pass
    conn.close()
    return world.physics.state.y.copy(), world.rotor_cmd.copy(), summary, stood, heard


def test_standing_answers_fly_what_the_commands_fly(monkeypatch):
    y_cmd, rotor_cmd, s_cmd, stood_cmd, _ = _hover_with_a_client(monkeypatch, standing=False)
    y, rotor, s, stood, heard = _hover_with_a_client(monkeypatch, standing=True)
    assert s["frames"] == s_cmd["frames"] == 300 and not stood_cmd
    # from the first good estimates on (about 0.5 s: before, the autopilots hover on the
    # model's thrust, no setpoint standing), every frame stood whole but UAV 2's telemetry
    # frames (10 Hz), on which UAVs 1 and 3 stood and UAV 2 answered by a command
    assert heard > 20  # the client heard UAV 2's streams: its frames were not all quiet
    assert stood.count(3) > 150 and stood.count(2) > 5 and set(stood) == {2, 3}
    np.testing.assert_array_equal(rotor, rotor_cmd)
    np.testing.assert_array_equal(y, y_cmd)  # the whole state, bit for bit


class _Port:
    def __init__(self, n):
        rng = np.random.default_rng(3)
        self.cond = threading.Condition()
        self.physics = type("P", (), {})()
        self.physics.p = type("Params", (), {})()
        self.physics.p.mix_inv = rng.normal(0.0, 1.0, (n, 4, 4))
        self.physics.p.rotor_thrust_max_n = rng.uniform(5.0, 8.0, n)


def test_a_frame_of_standing_rows_and_commands_is_mixed_as_commands_alone():
    """Some rows standing, one with a wrench command, one with a rotor command, one with
    nothing yet: the rotor rows written are those the same answers as commands give, and
    `missing` names the same UAVs."""
    n = 5
    uavs = [2, 3, 4, 5, 6]  # a subset of the world's UAVs: rows are not UAV - 1
    port = _Port(7)
    ref = CommandDriver(port, uavs)
    hosted = object.__new__(HostedAutopilots)  # its autopilots are not needed here
    CommandDriver.__init__(hosted, port, uavs)
    hosted._init_standing()
    rng = np.random.default_rng(4)
    wrench = np.column_stack([rng.uniform(5, 15, n), rng.normal(0, 0.2, (n, 3))])
    rotor = np.array([0.3, 0.4, 0.5, 0.6])
    frame = 7
    ref.frame = hosted.frame = frame
    for u in (2, 4):  # UAVs 2 and 4 stand
        ref.take(u, m.ActuatorCommand(u, frame, m.ACT_WRENCH, wrench[uavs.index(u)].copy()))
    # UAV 3 stood on frame 6, then answered frame 7 by a command: the command is newer
    hosted.stand([1], frame - 1, wrench + 1.0)
    for d in (ref, hosted):
        d.take(3, m.ActuatorCommand(3, frame, m.ACT_WRENCH, wrench[1].copy()))
        d.take(5, m.ActuatorCommand(5, frame, m.ACT_ROTOR, rotor.copy()))
    hosted.stand([0, 2], frame, wrench)
    # UAV 6 has not answered
    want, got = np.full((7, 4), -1.0), np.full((7, 4), -1.0)
    ref.apply(0, want, None)
    hosted.apply(0, got, None)
    np.testing.assert_array_equal(got, want)
    assert (got[5] == -1.0).all() and (got[0] == -1.0).all()  # UAV 6's and a UAV not its
    assert hosted.missing(frame, True) == ref.missing(frame, True) == [6]
    assert hosted.missing(frame + 1, True) == ref.missing(frame + 1, True) == uavs
    # every row standing: one call mixes them all, as the commands
    hosted.take(6, m.ActuatorCommand(6, frame, m.ACT_WRENCH, wrench[4].copy()))
    ref.take(6, m.ActuatorCommand(6, frame, m.ACT_WRENCH, wrench[4].copy()))
    for u in (3, 5):
        ref.take(u, m.ActuatorCommand(u, frame, m.ACT_WRENCH, wrench[uavs.index(u)].copy()))
    hosted.stand(list(range(n)), frame, wrench)
    ref.apply(0, want, None)
    hosted.apply(0, got, None)
    np.testing.assert_array_equal(got, want)
    assert hosted.missing(frame, True) == [] and hosted.missing(frame + 1, True) == uavs
    # a command after a frame stood whole: that row is flown by its command again
    for d in (ref, hosted):
        d.frame = frame + 1
        d.take(5, m.ActuatorCommand(5, frame + 1, m.ACT_ROTOR, rotor.copy()))
    for u in (2, 3, 4, 6):
        ref.take(u, m.ActuatorCommand(u, frame, m.ACT_WRENCH, wrench[uavs.index(u)].copy()))
    ref.apply(0, want, None)
    hosted.apply(0, got, None)
    np.testing.assert_array_equal(got, want)
    assert (got[4] == rotor).all()
    assert hosted.missing(frame + 1, True) == ref.missing(frame + 1, True) == [2, 3, 4, 6]
