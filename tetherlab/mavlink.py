"""pymavlink, imported once for MAVLink 2 (MAVLINK20 must be set before pymavlink loads)."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

__all__ = ["mavlink2", "mavutil"]
