"""The onboard computer of each UAV (the agent). Here so far: its pure observer (eq. 35) and
controllers (eq. 37, PID); the agent process itself is issue 5's remaining work."""
