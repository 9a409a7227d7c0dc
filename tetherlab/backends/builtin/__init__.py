"""The built-in backend: tetherlab's own autopilots (tetherlab/autopilot/), stepped inside
the world's process (driver.py), each its own MAVLink endpoint, gated on its agent in
lockstep; nothing else to start."""

from __future__ import annotations

from ..base import Backend


class Builtin(Backend):
    kind = "builtin"

    @staticmethod
    def driver():
        from .driver import HostedAutopilots

        return HostedAutopilots
