"""ArduCopter's parameters as each version names them, in one place (like dialects.py).

ArduPilot renames parameters now and then, and SITL drops a name it does not know from a
defaults file without a word (so a 2025 build silently ignored the SYSID_THISMAV and
SR1_* of parameter files written for 2023). Parameter files here use today's names; for
SITL, `defaults_text` writes every name a parameter has had (each build takes the one it
knows and drops the others), and an agent's check after boot (param_check.py) reads a
parameter under each of its names until one answers.

Renames (ArduPilot master, 2025-03; found in its sources, checked against builds of July
2023 and mid-2025): SYSID_THISMAV -> MAV_SYSID; the stream rates SRn_<group> of serial
channel n -> MAV(n+1)_<group>. PSC_ACC_XY_FILT, which earlier files set, was removed in 2021:
no build of these has it.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

RENAMED = {"SYSID_THISMAV": "MAV_SYSID", "SYSID_MYGCS": "MAV_GCS_SYSID"}  # old -> new
_SR = re.compile(r"^SR(\d)_(\w+)$")
_MAV = re.compile(r"^MAV(\d)_(\w+)$")
_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")  # MAVLink's param_id: 16 characters


class ParamFileError(ValueError):
    pass


def canonical(name: str) -> str:
    """Today's name of a parameter, from any name it has had."""
    if name in RENAMED:
        return RENAMED[name]
    sr = _SR.match(name)
    return f"MAV{int(sr.group(1)) + 1}_{sr.group(2)}" if sr else name


def names_of(name: str) -> tuple[str, ...]:
    """Every name the parameter has had, today's first."""
    new = canonical(name)
    old = [o for o, n in RENAMED.items() if n == new]
    mav = _MAV.match(new)
    if mav and int(mav.group(1)) >= 1:
        old.append(f"SR{int(mav.group(1)) - 1}_{mav.group(2)}")
    return (new, *old)


def read_parm(path: Path) -> dict[str, float]:
    """A parameter file (`NAME VALUE` per line, # comments, also `NAME,VALUE`), by today's
    names. An error names the file, the line and what is wrong."""
    out: dict[str, float] = {}
    for k, raw in enumerate(Path(path).read_text().splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        where = f"{path}:{k}: {raw.strip()!r}"
        if len(parts) != 2 or not _NAME.match(parts[0]):
            raise ParamFileError(f"{where}: expected NAME VALUE")
        try:
            value = float(parts[1])
        except ValueError:
            raise ParamFileError(f"{where}: {parts[1]!r} is not a number") from None
        if not math.isfinite(value):
            raise ParamFileError(f"{where}: {parts[1]!r} is not finite")
        out[canonical(parts[0])] = value
    return out


def defaults_text(params: dict[str, float]) -> str:
    """A defaults file for SITL with every name each parameter has had."""
    lines = [f"{n} {v:.9g}" for name, v in params.items() for n in names_of(name)]
    return "".join(line + "\n" for line in lines)


def same_value(expected: float, got: float) -> bool:
    """Equal as ArduPilot stores them (float32 on the wire)."""
    return math.isclose(got, expected, rel_tol=1e-5, abs_tol=1e-6)
