"""The ground station process: sends the mission, watches the agents through it, records what
reaches the ground, and says when the run is over.

Mission. Once every agent reports that it waits for one, the station publishes (and repeats
until each has taken it) the schedule in sim time: track_at_s, track_s, land_timeout_s.
Agents hold sim time still while they wait (lockstep), so the schedule is the same every run.
In realtime sim time has run meanwhile: track_at_s counts from the world's time then.

Recording, into the run directory (columns: docs/gcs.md):
- agent<I>.csv: each agent's state at each of its ticks (AgentStatus): phase, measured and
  desired position, desired velocity, the ESO's velocity and ξ̂, the command u;
- uwb.csv: the payload's UWB positions (validation only: they never reach an agent);
- events.jsonl: the world's events (tether slack / taut, touchdown, lift-off), every agent
  phase change, and the station's own (mission sent, run over);
- vehicle<I>.tlog: what autopilot I sends on MAVLink, as MAVProxy writes a .tlog (the station
  is one more client on its TCP port).

The run is over when every agent is done or has failed; the station prints its SUMMARY then.
"""

from __future__ import annotations

import csv
import json
import queue
import struct
import threading
import time
from pathlib import Path

from ..bus import messages as m
from ..bus import schemas
from ..bus.keys import PREFIX, agent_key, mission_key, over_key, world_key
from ..bus.records import AGENT_COLUMNS, UWB_COLUMNS
from ..bus.session import declare_publisher, intruder_counts, on_departure
from ..mavlink import mavutil, received
from ..mavlink.dialects import dialect_of_heartbeat
from ..runtime.files import write_atomic
from ..runtime.serve import announce
from ..runtime.shell import ProcessShell
from ..scenario import Config, ConfigError, uav_port

ENDED = (m.PHASE["done"], m.PHASE["failed"])
# Lockstep: sim time from the moment every agent waits for the mission to the step at which
# they go on with it (`start_s`), for the mission to reach them while an agent that ticks
# while it waits (ArduPilot) ticks on: about 50 ms of wall time at ArduPilot's speed, against
# the few ms the mission takes.
MISSION_START_S = 0.5
# what the station watches of a vehicle (events.jsonl: mode changes, arming, its texts);
# the others give its time (time_boot_ms)
_WATCHED = {"HEARTBEAT", "STATUSTEXT", "ATTITUDE", "LOCAL_POSITION_NED"}
ALL_LANDED = "every agent landed and disarmed"  # the ground station's one good end
GONE_GRACE_S = 1.0  # an agent's presence gone this long without its last state: lost


class _TlogWriter:
    """One more MAVLink client of an autopilot; every message it hears goes to a .tlog, and
    to `observe` (the station's watch on the vehicle: mode, arming, STATUSTEXT)."""

    def __init__(self, url: str, path: Path, observe=None):
        self.url, self.path = url, path
        self.observe = observe
        self.count = 0
        self.error: str | None = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        # an autopilot may open this port only later (ArduPilot SITL opens SERIAL1 once its
        # SERIAL0 client, the agent, has connected): retry until it does or the run ends
        while True:
            try:
                conn = mavutil.mavlink_connection(
                    self.url, source_system=255, source_component=190, autoreconnect=False
                )
                break
            except OSError as err:
                self.error = f"{self.url}: {err}"
                if self._stop.wait(0.5):
                    return
        self.error = None
        # the .tlog format (what MAVProxy writes): each message after its 8-byte big-endian
        # microsecond time; written here, as pymavlink logs only what a stream link reads
        log = open(self.path, "wb")  # noqa: SIM115 - closed in the finally below
        flushed = time.monotonic()
        # a UDP vehicle (PX4's ground-station link) sends to the ground station it has heard:
        # a ground station's HEARTBEAT once a second, as QGroundControl sends it
        greet = self.url.startswith("udpout:")
        greeted = 0.0
        try:
            while not self._stop.is_set():
                if greet and time.monotonic() - greeted >= 1.0:
                    greeted = time.monotonic()
                    conn.mav.heartbeat_send(
                        mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                    )
                msgs = received(conn)
                if not msgs:
                    conn.select(0.2)  # until bytes arrive (or a while, for the checks here)
                usec = int(time.time() * 1e6) & ~3
                for msg in msgs:
                    if msg.get_type() == "BAD_DATA":  # not what a .tlog holds
                        continue
                    self.count += 1
                    log.write(struct.pack(">Q", usec) + msg.get_msgbuf())
                    if self.observe is not None and msg.get_type() in _WATCHED:
                        self.observe(msg)
                if time.monotonic() - flushed >= 1.0:  # a kill -9 loses at most a second
                    flushed = time.monotonic()
                    log.flush()
        except OSError as err:
            self.error = f"{self.url}: {err}"
        finally:
            log.close()
            conn.close()

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)


class GroundStation(ProcessShell):
    def __init__(
        self,
        cfg: Config,
        out_dir: Path,
        *,
        run: str | None = None,
        endpoint: str | None = None,
        router: str | None = None,
        mode: str | None = None,
        track_s: float | None = None,
        tlog: bool = True,
        tlog_urls: list[str] | None = None,
        listen: bool = False,
    ):
        super().__init__(cfg, "gcs", run=run, endpoint=endpoint, router=router)
        sc = cfg.scenario
        self.cfg = cfg
        self.out = Path(out_dir)
        self.world_mode = mode or sc.world.mode
        self.n = cfg.n_uavs
        self.rate = sc.world.physics_rate_hz
        ms = sc.mission
        self.mission = {
            "track_at_s": ms.track_at_s,
            "track_s": ms.track_s if track_s is None else track_s,
            "land_timeout_s": ms.land_timeout_s,
        }
        self.tlog = tlog
        if tlog_urls is not None and len(tlog_urls) != cfg.n_uavs:
            raise ConfigError(
                f"--tlog-url: {len(tlog_urls)} URL(s) for the scenario's {cfg.n_uavs} UAV(s)"
            )
        self.tlog_urls = tlog_urls
        # the run's rendezvous when there is no world (autopilots elsewhere): the station
        # listens on the world's endpoint and the agents connect to it
        self.listen = listen
        self.phase = dict.fromkeys(range(1, self.n + 1))
        self.agent_step = dict.fromkeys(range(1, self.n + 1), 0)
        self.agent_release = dict.fromkeys(range(1, self.n + 1), 0)  # the last step released
        self.events: list[dict] = []
        self.last_row: dict[int, tuple] = {}
        self.last_status: dict = {}
        self.receive_lag = m.ReceiveLag("world status")
        self.agent_summaries: dict[str, dict] = {}  # as each agent ended (summaries.json)
        # each vehicle as its MAVLink says: armed (None: not heard yet), mode, its clock
        self.armed: dict[int, bool | None] = dict.fromkeys(range(1, self.n + 1))
        self.mode: dict[int, str | None] = dict.fromkeys(range(1, self.n + 1))
        self.vehicle_ms: dict[int, int | None] = dict.fromkeys(range(1, self.n + 1))
        # agents whose process went without a last state; those a [[faults]] agent_kill
        # kills are expected to (their vehicles must then land on their own failsafes)
        self.lost: set[int] = set()
        self.gone_at: dict[int, float] = {}  # presence ended (wall clock), not yet judged
        self.killed = {f.uav for f in sc.faults if f.kind == "agent_kill"}

        # the run directory's files, open while the station runs (`run`)
        self.files: list = []
        self.agent_csv: dict = {}
        self.uwb_csv = None
        self.events_file = None

    # ---- recording ----------------------------------------------------------------------

    def _event(self, ev: dict) -> None:
        self.events.append(ev)
        self.events_file.write(json.dumps(ev) + "\n")
        self.events_file.flush()

    def _on_agent(self, data: bytes) -> None:
        try:
            st = m.AgentStatus.decode(data)
        except m.DecodeError as err:
            self.drop("agent", err)
            return
        if not 1 <= st.uav <= self.n:
            return
        if st.step == 0 and st.phase == m.PHASE["start"]:
            # the state of its READY, put as its session opened: heard in some runs and not
            # in others (the routes to this station may not have reached the agent yet), so
            # neither a row nor an event. Its next state, at step 0 too, is repeated until
            # the mission comes.
            return
        key = (st.step, st.phase, st.release_step)
        if key == self.last_row.get(st.uav):
            return  # the agent repeats its state while it waits
        self.last_row[st.uav] = key
        row = [st.step / self.rate, st.step, m.PHASES[st.phase]]
        for v in (
            st.pos_meas_m,
            st.pos_des_m,
            st.vel_des_m_s,
            st.vel_est_m_s,
            st.xi_est_m_s2,
            st.accel_cmd_m_s2,
        ):
            row += [f"{x:.10g}" for x in v]
        self.agent_csv[st.uav].writerow(row)
        self.agent_step[st.uav] = max(self.agent_step[st.uav], st.step)
        if st.release_step != m.RELEASE_ALL:
            self.agent_release[st.uav] = st.release_step
        if st.phase != self.phase[st.uav]:
            self.phase[st.uav] = st.phase
            self._event(
                {
                    "t_s": st.step / self.rate,
                    "step": st.step,
                    "kind": "phase",
                    "body": f"uav{st.uav}",
                    "phase": m.PHASES[st.phase],
                }
            )

    def _on_uwb(self, data: bytes) -> None:
        try:
            p = m.PayloadPosition.decode(data)
        except m.DecodeError as err:
            self.drop("uwb", err)
            return
        self.uwb_csv.writerow([p.step / self.rate, p.step, *(f"{x:.10g}" for x in p.pos_enu_m)])

    def _now_s(self) -> float:
        """Sim time as the station knows it: its agents' latest tick."""
        return max(self.agent_step.values()) / self.rate

    def _on_vehicle(self, uav: int, msg) -> None:
        if msg.get_srcSystem() != uav or msg.get_srcComponent() != 1:
            return
        t = msg.get_type()
        if t in ("ATTITUDE", "LOCAL_POSITION_NED"):
            self.vehicle_ms[uav] = int(msg.time_boot_ms)
            return
        ev = {"t_s": self._now_s(), "kind": "vehicle", "body": f"uav{uav}"}
        if self.vehicle_ms[uav] is not None:
            ev["vehicle_time_s"] = self.vehicle_ms[uav] / 1000.0
        if t == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self._event({**ev, "what": "text", "severity": int(msg.severity), "text": text})
            return
        armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        mode = dialect_of_heartbeat(msg.autopilot).mode_name(msg.custom_mode)
        if mode != self.mode[uav]:
            self.mode[uav] = mode
            self._event({**ev, "what": "mode", "mode": mode})
        if armed != self.armed[uav]:
            self.armed[uav] = armed
            self._event({**ev, "what": "armed" if armed else "disarmed"})

    def _on_gone(self, key: str) -> None:
        """An agent's presence ended: at its end (done, failed), or without a word (lost).
        Which one is judged GONE_GRACE_S later: the end of a presence can overtake the last
        state that the agent published before it (they travel apart)."""
        try:
            uav = int(key.split("/")[-2])
        except (ValueError, IndexError):
            return
        if uav in self.phase:
            self.gone_at.setdefault(uav, time.monotonic())

    def _judge_gone(self) -> None:
        now = time.monotonic()
        for uav, at in list(self.gone_at.items()):
            if now - at < GONE_GRACE_S:
                continue
            del self.gone_at[uav]
            if self.phase[uav] in ENDED or uav in self.lost:
                continue
            self.lost.add(uav)
            self._event(
                {
                    # where its last state left it: lockstep holds the world there until
                    # its presence ends (a time that does not depend on when that is heard)
                    "t_s": self.agent_release[uav] / self.rate,
                    "kind": "agent_lost",
                    "body": f"uav{uav}",
                    "expected": uav in self.killed,  # the scenario kills it
                }
            )

    def _handle(self, kind: str, data) -> None:
        if kind == "agent":
            self._on_agent(data)
        elif kind == "vehicle":
            self._on_vehicle(*data)
        elif kind == "gone":
            self._on_gone(data)
        elif kind in ("agent_summary", "events", "status"):
            # JSON records: each checked by its schema before it is kept (bus/schemas.py)
            try:
                if kind == "agent_summary":
                    obj = schemas.agent_summary(data, n_uavs=self.n)
                    self.agent_summaries[f"agent{obj['uav']}"] = obj
                elif kind == "events":
                    self._event(schemas.world_event(data, n_uavs=self.n, physics_rate_hz=self.rate))
                else:
                    self.last_status = schemas.world_status(data)
                    self.receive_lag.add(self.last_status["sent_unix_ns"], time.time_ns())
            except schemas.RecordError as err:
                self.drop("agent summary" if kind == "agent_summary" else kind, err)
        elif kind == "uwb":
            self._on_uwb(data)

    # ---- the run ------------------------------------------------------------------------

    def _progress(self) -> None:
        st = self.last_status
        phases = [m.PHASES[p] if p is not None else "-" for p in self.phase.values()]
        announce(
            "PROGRESS",
            {
                # the world's time, or with no world the agents' (their wall-clock ticks)
                "sim_time_s": max(st.get("sim_time_s", 0.0), self._now_s()),
                "real_time_factor": st.get("real_time_factor", 0.0),
                "end_s": self.mission["track_at_s"] + self.mission["track_s"],
                "phases": phases,
            },
        )

    def run(self, ready=None) -> dict:
        self.out.mkdir(parents=True, exist_ok=True)
        # what `tetherlab report` reads the run by; `tetherlab run` writes it first, a
        # station started on its own (roles on separate hosts, containers) writes it here
        if not (self.out / "config.json").is_file():
            write_atomic(self.out / "config.json", json.dumps(self.cfg.resolved(), indent=1) + "\n")
        files = self.files = []

        def table(name, cols):
            f = open(self.out / name, "w", newline="")  # noqa: SIM115
            files.append(f)
            w = csv.writer(f)
            w.writerow(cols)
            return w

        self.agent_csv = {i: table(f"agent{i}.csv", AGENT_COLUMNS) for i in range(1, self.n + 1)}
        self.uwb_csv = table("uwb.csv", UWB_COLUMNS)
        self.events_file = open(self.out / "events.jsonl", "w")  # noqa: SIM115
        files.append(self.events_file)
        tlogs = []
        wall0 = time.monotonic()
        try:
            with self.open_session(listen=self.listen and not self.router) as session:
                put = self.inbox.put
                run = self.run_name
                subs = [
                    session.declare_subscriber(
                        f"{PREFIX}/{run}/agent/*/state",
                        lambda s: put(("agent", s.payload.to_bytes())),
                    ),
                    session.declare_subscriber(
                        world_key(run, "uwb"), lambda s: put(("uwb", s.payload.to_bytes()))
                    ),
                    session.declare_subscriber(
                        f"{PREFIX}/{run}/agent/*/summary",
                        lambda s: put(("agent_summary", s.payload.to_bytes())),
                    ),
                    session.declare_subscriber(
                        world_key(run, "events"), lambda s: put(("events", s.payload.to_bytes()))
                    ),
                    session.declare_subscriber(
                        world_key(run, "status"), lambda s: put(("status", s.payload.to_bytes()))
                    ),
                    # nothing more to record: stop with the world, saying so
                    self.follow_world(session),
                    on_departure(
                        session, f"{PREFIX}/{run}/agent/*/state", lambda k: put(("gone", k))
                    ),
                ]
                pub_mission = declare_publisher(session, mission_key(run))
                pub_over = declare_publisher(session, over_key(run))
                if ready:  # before the .tlog writers' threads: pymavlink's prints (stdout,
                    # not always a whole line) cannot come before it on the same line
                    agents = [agent_key(run, i) for i in range(1, self.n + 1)]
                    ready({"run": run, "out": str(self.out), "agents": agents})
                if self.tlog:
                    sc = self.cfg.scenario
                    # each autopilot's MAVLink port, as the agents reach it, unless told
                    urls = self.tlog_urls or [
                        sc.agent.mavlink_url.format(port=uav_port(sc.autopilot.tcp_base_port, i))
                        for i in range(1, self.n + 1)
                    ]
                    for i, url in enumerate(urls, 1):
                        observe = lambda msg, i=i: put(("vehicle", (i, msg)))  # noqa: E731
                        w = _TlogWriter(url, self.out / f"vehicle{i}.tlog", observe)
                        w.start()
                        tlogs.append(w)
                self._loop(pub_mission)
                self._catch_up(tlogs)
                if not self.stopped:  # the run ended on its own (not a signal, not the world):
                    # the world stops stepping; what it steps after this is no part of the run
                    over = {"reason": self.stop_reason, "t_s": self._now_s()}
                    pub_over.put(json.dumps(over))
                for s in subs:
                    s.undeclare()
        finally:
            for w in tlogs:
                w.stop()
            self._event(
                {
                    "t_s": self._now_s(),
                    "kind": "gcs",
                    "body": "gcs",
                    "what": "run over",
                    "reason": self.stop_reason,
                }
            )
            for f in files:
                f.close()
        phases = {f"uav{i}": m.PHASES[p] if p is not None else None for i, p in self.phase.items()}
        summary = {
            **self.shell_summary.as_dict(),
            "mission": self.mission,
            "phases": phases,
            "tlog_messages": {f"vehicle{i + 1}": w.count for i, w in enumerate(tlogs)},
            "tlog_errors": [w.error for w in tlogs if w.error],
            "lost_agents": sorted(self.lost),
            "receive_lag_ms": self.receive_lag.summary(),
            "bus_intruders": intruder_counts(),  # a secured bus's intruders (bus/session.py)
            "wall_time_s": time.monotonic() - wall0,
        }
        # every agent's summary as it came over the bus, and this one: the report's process
        # figures when the roles ran on other hosts (no launcher's run.json to hold them)
        kept = {**self.agent_summaries, "gcs": summary}
        write_atomic(self.out / "summaries.json", json.dumps(kept, indent=1) + "\n")
        return summary

    def _loop(self, pub_mission) -> None:
        sent = False
        last_send = last_progress = 0.0
        waiting = m.PHASE["mission"]
        while not self.stopped:
            try:
                kind, data = self.inbox.get(timeout=0.1)
                self._handle(kind, data)
            except queue.Empty:
                pass
            now = time.monotonic()
            phases = list(self.phase.values())
            if not sent and all(p == waiting for p in phases):
                # The schedule counts from now: sim time has run while the processes started
                # in realtime, and with ArduPilot SITL (which boots on sim time); in lockstep
                # with built-in autopilots it stood still at 0. Now = the last agent's tick
                # (in lockstep the step at which the last of them began to wait: the world
                # cannot pass it, so it is the same every run), in realtime the world's last
                # status if later (the world's time, a wall-clock matter there anyway).
                now = self._now_s()
                if self.world_mode != "lockstep":
                    now = max(now, float(self.last_status.get("sim_time_s", 0.0)))
                else:
                    # agents that tick while they wait (ArduPilot) go on at this step, not
                    # at whichever tick brings them the mission; those that hold sim time
                    # still need not (agents' _fly)
                    self.mission["start_s"] = now + MISSION_START_S
                self.mission["track_at_s"] += now
                sent = True
                write_atomic(self.out / "mission.json", json.dumps(self.mission, indent=1) + "\n")
                self._event(
                    {"t_s": 0.0, "kind": "gcs", "body": "gcs", "what": "mission", **self.mission}
                )
            if sent and any(p == waiting for p in phases) and now - last_send > 0.2:
                last_send = now
                pub_mission.put(json.dumps(self.mission))
            if now - last_progress > 0.5:
                last_progress = now
                self._progress()
                for f in self.files:  # a kill -9 loses at most the last half second
                    f.flush()
            self._judge_gone()
            if self._over():
                # what is still queued belongs to the run
                while True:
                    try:
                        self._handle(*self.inbox.get_nowait())
                    except queue.Empty:
                        break
                failed = [i for i, p in self.phase.items() if p == m.PHASE["failed"]]
                unexpected = sorted(self.lost - self.killed)
                if failed:
                    self.stop_reason = f"agent(s) {failed} failed"
                elif unexpected:
                    self.stop_reason = (
                        f"agent(s) {unexpected} lost: the process ended without a last state"
                    )
                else:  # a killed agent's vehicle landed and disarmed on its own failsafes
                    self.stop_reason = ALL_LANDED
                return

    def _catch_up(self, tlogs, timeout_s: float = 3.0) -> None:
        """At the end, whatever order the bus's and the links' threads ran in: every ended
        agent's summary is here, and what each vehicle sent up to the agents' last tick is
        recorded (its disarm, say): wait until every watched vehicle's clock has passed that
        tick (the world runs on meanwhile), a few seconds at most."""
        if self.stopped:  # stopped from outside (the world ended, a signal): no waiting
            return
        end_ms = self._now_s() * 1000.0
        watched = [i for i, w in enumerate(tlogs, 1) if w.error is None and w.count]
        ended = [f"agent{i}" for i, p in self.phase.items() if p in ENDED]
        limit = time.monotonic() + timeout_s
        while time.monotonic() < limit:
            vehicles = all((self.vehicle_ms[i] or 0) > end_ms for i in watched)
            if vehicles and all(a in self.agent_summaries for a in ended):
                return
            try:
                self._handle(*self.inbox.get(timeout=0.05))
            except queue.Empty:
                pass

    def _over(self) -> bool:
        """Every agent done or failed; an agent that is lost, once its vehicle has
        disarmed (watched through its .tlog link; without one, at once)."""
        for i, p in self.phase.items():
            if p in ENDED:
                continue
            if i not in self.lost or (self.tlog and self.armed[i] is not False):
                return False
        return True
