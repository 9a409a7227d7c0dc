"""PX4 SITL through its simulator interface (link.py, the messages in
hil.py): one PX4 instance per UAV, -i{b + I - 1} with b = [px4] instance_base,
connecting to tcp 4560 + b + I - 1.

PX4 boots on its own clock first: until its first HIL_ACTUATOR_CONTROLS it does not answer
sensors, so the world feeds it HIL_SENSOR of the vehicle at rest on the ground, paced by the
wall clock (the pre-roll), while the start-up barrier waits. From its first answer on, PX4's
clock is the world's plus the pre-roll (`offset_us`): each frame starts with one HIL_SENSOR
at the frame's time, and in lockstep the world waits for the HIL_ACTUATOR_CONTROLS of that
time before stepping it, so every PX4 and every other vehicle moves through the same frames.
With gate_agents the sensors of a step wait until the UAV's agent has released it (as the
ArduPilot driver's replies do). HIL_GPS goes out with each new fix of the scenario's GNSS
receiver. A restarted PX4 gets its vehicle back as the run began, and boots again.
"""

from __future__ import annotations

import time
import zlib

import numpy as np

from ...bus import messages as m
from ...mavlink import mavlink2 as ml
from ...model import frames
from ...model.frames import EARTH_FIELD_ENU_GAUSS
from ...model.tension import GRAVITY_VEC_M_S2
from ...world.drivers.base import Driver
from . import hil as ph
from .barometer import Barometer
from .link import Px4Link

PREROLL_BURST = 50  # most pre-roll sensor messages per call (a late wait catches up)


class Px4Sitl(Driver):
    kind = "px4"
    reads_agent_release = True  # PX4 cannot be gated: the sensors that clock it are

    def __init__(self, port, uavs):
        super().__init__(port, uavs)
        sc = port.cfg.scenario
        px = sc.px4
        a = sc.autopilot
        self.instance_base = px.instance_base
        self.origin = (a.origin_lat_deg, a.origin_lon_deg, a.origin_alt_m)
        self.initial = port.physics.state.copy()  # what a restarted PX4's vehicle gets back
        self.frame_us = round(1e6 / sc.world.control_rate_hz)
        self.imu_profile = port.cfg.imu
        seed = sc.seed
        self.rng = {u: np.random.default_rng([seed, zlib.crc32(b"px4-preroll"), u]) for u in uavs}
        self.baro = {
            u: Barometer(
                px.baro_noise_hpa,
                px.baro_drift_hpa,
                px.baro_drift_tau_s,
                np.random.default_rng([seed, zlib.crc32(b"baro"), u]),
            )
            for u in uavs
        }
        self.imu: dict[int, m.Imu] = {}  # newest IMU sample per UAV
        self.fix: dict[int, m.GnssFix] = {}  # newest GNSS fix not sent yet
        self.offset_us: dict[int, int] = {}  # PX4's time at world time 0, once it answers
        self.preroll_us = dict.fromkeys(uavs, 0)  # PX4's time during its boot
        self.preroll_wall: dict[int, float] = {}
        self.sent_step: dict[int, int] = {}  # the step of the last HIL_SENSOR
        self.awaiting_us: dict[int, int] = {}  # lockstep: the HIL_SENSOR time to be answered
        self.boots = dict.fromkeys(uavs, 0)
        self.link: Px4Link | None = None

    # ---- set-up -------------------------------------------------------------------------

    def open(self, session) -> None:
        self.link = Px4Link(
            self.uavs, self.port.cond, self.port.drop, instance_base=self.instance_base
        )
        rec = self.port.record_dir
        # a sample of the exchange (its first messages), for replay tests and bug reports
        self.link.start(rec / "px4_link.jsonl" if rec else None)

    def ready_info(self) -> dict:
        return {
            "px4_uavs": {
                u: f"tcp:127.0.0.1:{ph.port_for(u, self.instance_base)}" for u in self.uavs
            }
        }

    def on_sample(self, uav, stream, msg) -> bool:
        if stream == "imu":
            self.imu[uav] = msg
            return True  # PX4 reads it from HIL_SENSOR: no one on the bus does
        if stream in ("rtk", "gps"):
            self.fix[uav] = msg
        return False

    # ---- the frame ----------------------------------------------------------------------

    def start_frame(self, clock: m.Clock) -> None:
        for u in self.uavs:
            if u in self.offset_us:
                if self.sent_step.get(u) != clock.step:  # the first frame: not sent at an end
                    self._send_sensors(u, clock.step)
            else:
                self._preroll(u)

    def serve(self) -> None:
        link = self.link
        for u in self.uavs:
            if u in link.restarted:
                link.restarted.discard(u)
                self._restarted(u)
            if u not in self.offset_us:
                p = link.peers[u]
                if p.actuators is not None:  # its first answer: PX4 has booted
                    self.offset_us[u] = self.preroll_us[u] + self.frame_us
                else:
                    self._preroll(u)

    def has_work(self) -> bool:
        link = self.link
        return bool(link.restarted) or any(
            u not in self.offset_us and link.peers[u].actuators is not None for u in self.uavs
        )

    def missing(self, frame, lockstep):
        peers = self.link.peers
        out = []
        for u in self.uavs:
            p = peers[u]
            if p.closed:
                continue  # PX4 exited: nothing will come (the launcher names it)
            if u not in self.offset_us:
                out.append(u)  # not booted: the start-up barrier waits for it
            elif self.port.gate_agents and u not in self.port.agent_release:
                out.append(u)  # booted before its agent is up: its clock waits for it
            elif lockstep and u in self.awaiting_us:
                act = p.actuators
                if act is None or act.time_usec < self.awaiting_us[u]:
                    out.append(u)
        return out

    def missing_text(self, uavs) -> str:
        booting = [u for u in uavs if u not in self.offset_us]
        parts = []
        if booting:
            unconnected = [u for u in booting if self.link.peers[u].conn is None]
            parts.append(
                f"PX4 SITL of UAV(s) {booting} not booted"
                + (f" (never connected: {unconnected})" if unconnected else "")
            )
        no_agent = [
            u
            for u in uavs
            if u not in booting and self.port.gate_agents and u not in self.port.agent_release
        ]
        if no_agent:
            parts.append(f"PX4 SITL of UAV(s) {no_agent} booted, waiting for its agent")
        late = [u for u in uavs if u not in booting and u not in no_agent]
        if late:
            parts.append(f"no HIL_ACTUATOR_CONTROLS from the PX4 SITL of UAV(s) {late}")
        return "; ".join(parts)

    def apply(self, step, rotor_cmd, tension_n) -> None:
        peers = self.link.peers
        for u in self.uavs:
            act = peers[u].actuators
            if act is not None and u in self.offset_us:
                rotor_cmd[u - 1] = ph.rotor_commands(act.controls, bool(act.mode & ph.ARMED))

    def end_frame(self, step, rotor_cmd, wind, force) -> None:
        port = self.port
        booted = [u for u in self.uavs if u in self.offset_us]
        if not booted:
            return
        if port.gate_agents:
            release = port.agent_release
            deadline = time.monotonic() + port.cfg.scenario.world.lockstep_timeout_s
            late = port.wait(lambda: [u for u in booted if step > release.get(u, 0)], deadline)
            for u in late:
                port.lockstep_timeout(u, f"agent {u} did not release step {step}")
        for u in booted:
            self._send_sensors(u, step)

    # ---- messages -----------------------------------------------------------------------

    def _send_sensors(self, u: int, step: int) -> None:
        """HIL_SENSOR (and HIL_GPS with a new fix) for UAV I at `step`."""
        t_us = self.offset_us[u] + round(step * 1e6 / self.port.rate_hz)
        s = self.port.physics.state
        i = u - 1
        imu = self.imu.get(u)
        if imu is not None:
            acc, gyr, mag = imu.accel_flu_m_s2, imu.gyro_flu_rad_s, imu.mag_flu_gauss
        else:  # before the world's first IMU sample: at rest, as in the pre-roll
            acc, gyr, mag = self._at_rest(u)
        alt = self.origin[2] + float(s.uav_pos_m[i, 2])
        pressure, temp = self.baro[u].measure(alt, self.frame_us * 1e-6)
        link = self.link
        link.send(
            u,
            ph.hil_sensor(
                t_us,
                frames.flu_to_frd(acc),
                frames.flu_to_frd(gyr),
                frames.flu_to_frd(mag),
                pressure,
                temp,
            ),
        )
        fix = self.fix.pop(u, None)
        if fix is not None:
            link.send(u, ph.hil_gps(t_us, self.origin, fix))
        if link.peers[u].state_interval_us is not None:
            link.send(u, self._state_quaternion(u, t_us))
        self.sent_step[u] = step
        self.awaiting_us[u] = t_us

    def _preroll(self, u: int) -> None:
        """While PX4 boots: sensors of the vehicle at rest, at PX4's rate of wall time."""
        p = self.link.peers[u]
        if p.conn is None:
            self.preroll_wall.pop(u, None)
            return
        now = time.monotonic()
        wall0 = self.preroll_wall.setdefault(u, now)
        due = int((now - wall0) * 1e6 / self.frame_us) - self.preroll_us[u] // self.frame_us
        s = self.port.physics.state
        alt = self.origin[2] + float(s.uav_pos_m[u - 1, 2])
        for _ in range(max(0, min(due, PREROLL_BURST))):
            self.preroll_us[u] += self.frame_us
            acc, gyr, mag = self._at_rest(u)
            pressure, temp = self.baro[u].measure(alt, self.frame_us * 1e-6)
            msg = ph.hil_sensor(
                self.preroll_us[u],
                frames.flu_to_frd(acc),
                frames.flu_to_frd(gyr),
                frames.flu_to_frd(mag),
                pressure,
                temp,
            )
            if not self.link.send(u, msg):
                return

    def _at_rest(self, u: int):
        """IMU readings (FLU) of UAV I at rest in its initial attitude, with the IMU
        profile's white noise (PX4 refuses to arm on readings that never change)."""
        q = self.port.physics.state.uav_quat[u - 1]
        p = self.imu_profile
        z = self.rng[u].standard_normal((3, 3))
        acc = (
            frames.rotate_to_body(q, -GRAVITY_VEC_M_S2) + (p.accel_noise_m_s2 if p else 0.02) * z[0]
        )
        gyr = (p.gyro_noise_rad_s if p else 0.002) * z[1]
        mag = (
            frames.rotate_to_body(q, EARTH_FIELD_ENU_GAUSS)
            + (p.mag_noise_gauss if p else 0.003) * z[2]
        )
        return acc, gyr, mag

    def _state_quaternion(self, u: int, t_us: int):
        """HIL_STATE_QUATERNION: the truth, which PX4 logs as its ground truth."""
        s = self.port.physics.state
        i = u - 1
        q_ned = frames.quat_enu_flu_to_ned_frd(s.uav_quat[i])
        om = frames.flu_to_frd(s.uav_omega_rad_s[i])
        lat, lon, alt = frames.enu_to_geodetic(self.origin, s.uav_pos_m[i])
        v = frames.enu_to_ned(s.uav_vel_m_s[i])
        return ml.MAVLink_hil_state_quaternion_message(
            t_us,
            [float(c) for c in q_ned],
            *(float(c) for c in om),
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            *(max(-32767, min(32767, round(c * 100))) for c in v),
            0,
            0,
            0,
            0,
            0,
        )

    def _restarted(self, u: int) -> None:
        """A new PX4 on UAV I's port: its vehicle as the run began, and a new boot."""
        self.restore_vehicle(u, self.initial)
        self.offset_us.pop(u, None)
        self.awaiting_us.pop(u, None)
        self.preroll_us[u] = 0
        self.preroll_wall.pop(u, None)
        self.boots[u] += 1
        step = max(self.sent_step.values(), default=0)  # where the world is
        self.port.event(step, "autopilot_restart", f"uav{u}", what="PX4 SITL restarted")

    def summary(self) -> dict:
        link = self.link
        peers = link.peers if link else {}
        return {
            "px4_uavs": self.uavs,
            "px4_connections": {u: p.connections for u, p in peers.items()},
            "px4_actuator_messages": {u: p.actuator_count for u, p in peers.items()},
            "px4_closed": [u for u, p in peers.items() if p.closed],
            "px4_boot_s": {
                u: round((o - self.frame_us) * 1e-6, 3) for u, o in self.offset_us.items()
            },
            # wall ms from a HIL_SENSOR to its HIL_ACTUATOR_CONTROLS (link.py RoundTrips)
            "px4_round_trip_ms": {u: p.round_trips.summary() for u, p in peers.items()},
        }

    def close(self, reason) -> None:
        if self.link is not None:
            self.link.close()
