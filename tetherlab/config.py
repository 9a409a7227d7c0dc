"""Run configuration: TOML files loaded into typed, validated models.

A scenario file names its vehicle and payload profiles: a bare name ("qdrone") is a profile
shipped in tetherlab/profiles/, anything ending in .toml is a path relative to the file that
names it. Every error is a ConfigError naming the file, the key and the value.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .model.tension import GRAVITY_M_S2

PROFILE_DIR = Path(__file__).parent / "profiles"

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class ConfigError(Exception):
    """A configuration problem; str() names file, key and value."""


class _Strict(BaseModel):
    # strict: no "1.0" -> 1.0 coercion; ints are still accepted where floats are expected.
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


# ---- profiles ---------------------------------------------------------------------------


class UavProfile(_Strict):
    """A multi-rotor's parameters as the model and the simulation use them."""

    name: str
    description: str = ""
    source: str = ""  # where the numbers come from
    mass_kg: Positive
    thrust_max_n: Positive  # f_max: all rotors at full thrust
    thrust_min_n: NonNegative = 0.0
    inertia_kg_m2: Annotated[list[Positive], Field(min_length=3, max_length=3)]  # Ixx Iyy Izz
    # l_phi, l_theta of eq. 26: half the roll and pitch motor-to-motor distances.
    arm_length_m: Annotated[list[Positive], Field(min_length=2, max_length=2)]

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2


class PayloadProfile(_Strict):
    name: str
    description: str = ""
    source: str = ""
    mass_kg: Positive


# ---- scenario ---------------------------------------------------------------------------


class UavSection(_Strict):
    profile: str
    count: Annotated[int, Field(ge=1, le=64)]


class PayloadSection(_Strict):
    profile: str


class TethersSection(_Strict):
    length_m: list[Positive]  # one per UAV
    tension_min_n: NonNegative = 0.5  # T_min of eq. 4: keeps a tether taut


class FormationSection(_Strict):
    """Nominal tether directions (the planner's starting formation) and its constraints."""

    inclination_deg: list[NonNegative]  # from +z, one per UAV
    azimuth_deg: list[float]  # from +x toward +y, one per UAV
    min_tether_angle_deg: Annotated[float, Field(ge=0, lt=180)] = 30.0  # β of section 3
    # d̃ of Assumption 1: if set, T_max is eq. 12's worst case instead of eq. 7.
    disturbance_bound_m_s2: NonNegative | None = None


class SinusoidTrajectory(_Strict):
    """r(t) = offset + amplitude * sin(omega t + phase), per axis of F0 (z up)."""

    kind: Literal["sinusoid"]
    amplitude_m: Vec3
    omega_rad_s: Vec3
    phase_rad: Vec3 = [0.0, 0.0, 0.0]
    offset_m: Vec3 = [0.0, 0.0, 0.0]


class PlanSection(_Strict):
    duration_s: Positive = 120.0
    rate_hz: Positive = 100.0


class AnalysisSection(_Strict):
    """The paper's configuration cases (section 2.3); defaults are the paper's values."""

    payload_masses_kg: list[Positive] = [0.5, 1.0, 1.5, 2.0]
    inclinations_deg: list[NonNegative] = [60.0, 45.0, 30.0, 15.0]  # case three
    azimuths_deg: list[float] = [0.0, 120.0, -120.0]  # case two
    planar_inclinations_deg: list[float] = [60.0, 0.0, -60.0]  # case one, signed
    accelerations_m_s2: list[NonNegative] = [0.0, 2.0, 4.0]  # case four, magnitudes
    accel_direction: Vec3 = [1.0, 0.0, 0.0]
    tension_min_n: NonNegative = 0.0


class Scenario(_Strict):
    name: str
    description: str = ""
    seed: int = 0
    uav: UavSection
    payload: PayloadSection
    tethers: TethersSection
    formation: FormationSection
    trajectory: SinusoidTrajectory
    plan: PlanSection = PlanSection()
    analysis: AnalysisSection = AnalysisSection()


@dataclass(frozen=True)
class Config:
    """A scenario with its profiles resolved."""

    path: Path
    scenario: Scenario
    uav: UavProfile
    payload: PayloadProfile

    @property
    def n_uavs(self) -> int:
        return self.scenario.uav.count


# ---- loading ----------------------------------------------------------------------------


def _key(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _lookup(data: Any, loc: tuple[Any, ...]) -> Any:
    for part in loc:
        try:
            data = data[part]
        except (KeyError, IndexError, TypeError):
            return None
    return data


def _validate(model: type[_Strict], data: dict, path: Path) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as err:
        lines = []
        for e in err.errors():
            loc = tuple(e["loc"])
            if e["type"] == "missing":
                lines.append(f"{path}: missing key '{_key(loc)}'")
            elif e["type"] == "extra_forbidden":
                lines.append(f"{path}: unknown key '{_key(loc)}'")
            else:
                val = _lookup(data, loc)
                lines.append(f"{path}: key '{_key(loc)}' = {val!r}: {e['msg']}")
        raise ConfigError("\n".join(lines)) from None


def read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def _profile_path(ref: str, kind: str, referrer: Path, key: str) -> Path:
    """A bare name is a built-in profile; a name ending in .toml is relative to `referrer`."""
    if ref.endswith(".toml"):
        found = (referrer.parent / ref).resolve()
        if not found.exists():
            raise ConfigError(f"{referrer}: key '{key}' = {ref!r}: no such file {found}")
        return found
    builtin = PROFILE_DIR / kind / f"{ref}.toml"
    if not builtin.exists():
        known = ", ".join(sorted(p.stem for p in (PROFILE_DIR / kind).glob("*.toml")))
        raise ConfigError(
            f"{referrer}: key '{key}' = {ref!r}: no built-in {kind} profile of that name "
            f"(known: {known})"
        )
    return builtin


def load_uav_profile(path: Path) -> UavProfile:
    prof = _validate(UavProfile, read_toml(path), path)
    if prof.thrust_max_n <= prof.hover_thrust_n:
        raise ConfigError(
            f"{path}: key 'thrust_max_n' = {prof.thrust_max_n}: below the hover thrust "
            f"m g = {prof.hover_thrust_n:.3f} N: this UAV cannot fly"
        )
    if prof.thrust_min_n >= prof.thrust_max_n:
        raise ConfigError(
            f"{path}: key 'thrust_min_n' = {prof.thrust_min_n}: not below thrust_max_n"
        )
    return prof


def load_payload_profile(path: Path) -> PayloadProfile:
    return _validate(PayloadProfile, read_toml(path), path)


def load_config(path: str | Path) -> Config:
    path = Path(path)
    data = read_toml(path)
    sc: Scenario = _validate(Scenario, data, path)
    n = sc.uav.count
    for key, values in (
        ("tethers.length_m", sc.tethers.length_m),
        ("formation.inclination_deg", sc.formation.inclination_deg),
        ("formation.azimuth_deg", sc.formation.azimuth_deg),
    ):
        if len(values) != n:
            raise ConfigError(
                f"{path}: key '{key}' = {values!r}: has {len(values)} entries, uav.count is {n}"
            )
    for i, incl in enumerate(sc.formation.inclination_deg):
        if incl >= 90.0:
            raise ConfigError(
                f"{path}: key 'formation.inclination_deg[{i}]' = {incl}: a tether at or "
                "beyond 90° from the vertical cannot hold the payload up"
            )
    for i, incl in enumerate(sc.analysis.inclinations_deg):
        if incl >= 90.0:
            raise ConfigError(
                f"{path}: key 'analysis.inclinations_deg[{i}]' = {incl}: must be below 90°"
            )
    for i, incl in enumerate(sc.analysis.planar_inclinations_deg):
        if abs(incl) >= 90.0:
            raise ConfigError(
                f"{path}: key 'analysis.planar_inclinations_deg[{i}]' = {incl}: "
                "must be within (-90°, 90°)"
            )
    if math.hypot(*sc.analysis.accel_direction) == 0.0:
        raise ConfigError(f"{path}: key 'analysis.accel_direction' = [0, 0, 0]: not a direction")
    uav = load_uav_profile(_profile_path(sc.uav.profile, "uav", path, "uav.profile"))
    payload = load_payload_profile(
        _profile_path(sc.payload.profile, "payload", path, "payload.profile")
    )
    return Config(path, sc, uav, payload)
