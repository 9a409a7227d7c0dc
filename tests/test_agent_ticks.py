"""An agent's tick sources (agents/ticks.py), without a process: the world's ticks as the
bus's receive thread queues them, and the wall clock of a vehicle flown elsewhere."""

import queue

from tetherlab.agents.ticks import WallTicks, WorldTicks
from tetherlab.bus import messages as m

WORLD = 0x5EED
RATE_HZ = 1000
TICK_STEPS = 100  # 10 Hz at 1 kHz


def _source(realtime=False):
    inbox: queue.Queue = queue.Queue()
    drops = []
    ticks = WorldTicks(
        inbox,
        WORLD,
        drop=lambda stream, why: drops.append((stream, str(why))),
        other_world=lambda tick: f"a tick of world {tick.world:#x}",
        realtime=realtime,
        tick_steps=TICK_STEPS,
    )
    return ticks, inbox, drops


def _tick(step, world=WORLD, sent_ns=0, samples=()):
    clock = m.Clock(step // 10, step, RATE_HZ, world, sent_unix_ns=sent_ns)
    return m.Tick(clock, tuple(samples)).encode()


def test_the_first_tick_at_the_target_or_later_ends_the_wait():
    ticks, inbox, drops = _source()
    for step in (100, 150, 200, 300):  # 100: the one before; 200 is waited for
        inbox.put((0, _tick(step)))
    assert ticks.wait(100, 200, stopped=lambda: False, idle=lambda: None) == 200
    assert inbox.qsize() == 1  # lockstep: the next tick is the next wait's
    assert ticks.passed_over == 0 and drops == []


def test_a_malformed_tick_and_another_worlds_are_dropped_and_named():
    ticks, inbox, drops = _source()
    inbox.put((0, b"\x00"))
    inbox.put((0, _tick(200, world=WORLD ^ 1)))
    inbox.put((7_500_000, _tick(200, sent_ns=5_000_000)))
    assert ticks.wait(100, 200, stopped=lambda: False, idle=lambda: None) == 200
    assert [s for s, _ in drops] == ["tick", "tick"]
    assert drops[1][1] == f"a tick of world {WORLD ^ 1:#x}"
    lag = ticks.receive_lag.summary()
    assert lag["samples"] == 1 and lag["p50"] == 2.5  # ms: arrival minus the world's stamp


def test_realtime_goes_on_from_the_newest_tick_and_counts_those_passed_over():
    ticks, inbox, _ = _source(realtime=True)
    for step in (200, 300, 400, 500):  # the agent was late: three more came meanwhile
        inbox.put((0, _tick(step, samples=[b"s%d" % step])))
    assert ticks.wait(100, 200, stopped=lambda: False, idle=lambda: None) == 500
    assert ticks.passed_over == 3 and inbox.empty()
    # a tick passed over still brought its samples: none is lost, the oldest first
    assert ticks.take_samples() == [b"s200", b"s300", b"s400", b"s500"]
    assert ticks.take_samples() == []


def test_every_tick_taken_hands_over_its_samples_and_a_dropped_one_none():
    ticks, inbox, drops = _source()
    inbox.put((0, _tick(100, samples=[b"a", b"b"])))  # before the target: taken all the same
    inbox.put((0, _tick(200, world=WORLD ^ 1, samples=[b"forged"])))
    inbox.put((0, _tick(200, samples=[b"c"])))
    assert ticks.wait(100, 200, stopped=lambda: False, idle=lambda: None) == 200
    assert ticks.take_samples() == [b"a", b"b", b"c"] and len(drops) == 1


def test_a_tick_s_encoding_is_refused_where_it_does_not_add_up():
    """Each sample is counted and sized: a cut, padded or miscounted tick is refused whole
    (its samples are not guessed at), with the reason."""
    good = _tick(200, samples=[b"abc", b"de"])
    assert m.Tick.decode(good).samples == (b"abc", b"de")
    for bad, why in (
        (good[:-1], "sample 2 of 2 truncated"),
        (good + b"\x00", "1 bytes after its 2 samples"),
        (good[:-4], "truncated at sample 2 of 2"),
        (good[:10], "shorter than its clock and count"),
        (m.Clock(20, 200, RATE_HZ, WORLD).encode(), "message type 1, expected 9"),
    ):
        try:
            m.Tick.decode(bad)
        except m.DecodeError as err:
            assert why in str(err), (why, str(err))
        else:
            raise AssertionError(f"taken: {why}")


def test_a_wait_idles_while_nothing_comes_and_ends_at_a_stop():
    ticks, _, _ = _source()
    idled = []
    step = ticks.wait(100, 200, stopped=lambda: len(idled) >= 2, idle=lambda: idled.append(1))
    assert step == 100 and len(idled) == 2  # no tick came: the step is unchanged


def test_wall_ticks_come_at_their_period_on_the_clock_from_start():
    now = [50.0]
    idled = []

    def idle():
        idled.append(now[0])
        now[0] += 0.03  # each idle call: 30 ms of this clock

    ticks = WallTicks(RATE_HZ, clock=lambda: now[0])
    now[0] = 100.0
    ticks.start()
    assert ticks.wait(0, 100, stopped=lambda: False, idle=idle) == 100
    # due at 100.1 s: idle at 100.00, .03, .06, .09; the clock then reads 100.12
    assert idled == [100.0, 100.03, 100.06, 100.09]
    assert ticks.wait(100, 200, stopped=lambda: False, idle=idle) == 200
    assert len(idled) == 7  # due at 100.2: .12, .15, .18
    assert ticks.wait(200, 300, stopped=lambda: True, idle=idle) == 300  # a stop: no wait
    assert ticks.receive_lag.summary()["samples"] == 0  # no world, no lag to give


def test_flight_stats_give_the_summarys_tracking_and_timing_figures():
    from tetherlab.agents.flight_stats import FlightStats

    stats = FlightStats()
    for k, err in enumerate([0.1, 0.3, 0.2, 0.2]):  # ticks every 100 ms, one 10 ms late
        stats.tracked(err, 0.1 * k + (0.01 if k == 2 else 0.0))
    assert stats.lose_position(12.0) and not stats.lose_position(12.1)  # one loss at a time
    assert stats.position_lost
    assert stats.regain_position(13.5) and not stats.regain_position(14.0)
    f = stats.figures()
    assert f["ticks"] == 4 and f["mean_error_m"] == 0.2 and f["max_error_m"] == 0.3
    # gaps 100, 110, 90 ms around their median 100: jitter 0, 10, 10 ms
    assert abs(f["tick_interval_ms_median"] - 100.0) < 1e-9
    assert abs(f["jitter_ms_p99"] - 10.0) < 1e-6 and abs(f["jitter_ms_p50"] - 10.0) < 1e-6
    assert f["position_losses"] == [[12.0, 13.5]]
    empty = FlightStats().figures()  # a flight that never tracked says so, no nan
    assert empty["ticks"] == 0 and empty["tick_interval_ms_median"] is None
