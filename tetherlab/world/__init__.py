"""The world process: coupled UAV-tether-payload physics, wind, sensors, and its bus loop."""
