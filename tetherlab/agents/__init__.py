"""The onboard computer of each UAV (the agent): its pure observer (eq. 35, observer.py),
controllers (eq. 37 and the PID, control.py; velocity.py, the PID's velocity filter), its
on-board reference r_id (reference.py), and the agent process (process.py: Zenoh in,
MAVLink out, the lockstep gate)."""
