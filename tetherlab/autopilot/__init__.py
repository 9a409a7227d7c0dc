"""The built-in SITL flight controller between its MAVLink clients (the agent, a GCS) and the
world: one per UAV, each in a process of its own (`tetherlab autopilot`, over Zenoh) or
several stepped inside the world's process (host.py, what `run` and `sitl` do). ArduPilot
Copter behaviour by default, PX4 by dialect.

estimator.py  attitude and position estimate from the world's sensor streams (never truth)
control.py    eq. 27 thrust mapping, eq. 38 attitude loop, position and velocity loops (pure)
vehicle.py    modes, arming, take-off, landing, targets, failsafes (pure, no I/O)
params.py     the parameter table served over MAVLink
link.py       MAVLink endpoints: TCP server, UDP out, parsing, signing, garbage counting
process.py    the process: the world link, the vehicle, telemetry
host.py       several autopilots stepped in the world's process, by a call
mission.py    the MAVLink mission protocol and AUTO's legs
"""
