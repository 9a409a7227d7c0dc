"""A flight controller's barometer and the atmosphere it reads: what PX4's HIL_SENSOR
carries (abs_pressure, temperature) and only PX4 wants of the world."""

from __future__ import annotations

import math

from ...world.sensors import gauss_markov

# International Standard Atmosphere, troposphere
_P0_HPA, _T0_K, _LAPSE_K_M, _G, _R_AIR = 1013.25, 288.15, 0.0065, 9.80665, 287.053


def isa_pressure_hpa(alt_amsl_m: float) -> float:
    """Static pressure at an altitude above mean sea level (ISA troposphere)."""
    t = _T0_K - _LAPSE_K_M * alt_amsl_m
    return _P0_HPA * (t / _T0_K) ** (_G / (_R_AIR * _LAPSE_K_M))


def isa_temperature_c(alt_amsl_m: float) -> float:
    return _T0_K - _LAPSE_K_M * alt_amsl_m - 273.15


def pressure_altitude_m(pressure_hpa: float) -> float:
    """The altitude the ISA gives a pressure (isa_pressure_hpa's inverse)."""
    return (_T0_K / _LAPSE_K_M) * (1.0 - (pressure_hpa / _P0_HPA) ** (_R_AIR * _LAPSE_K_M / _G))


class Barometer:
    """A flight controller's barometer, for an autopilot that wants one (PX4's HIL_SENSOR):
    the ISA static pressure at the UAV's altitude above mean sea level, with a first-order
    Gauss-Markov drift (weather, temperature: what makes a baro altitude wander by decimetres
    over minutes) and white noise, per UAV, from its own generator."""

    def __init__(self, noise_hpa: float, drift_hpa: float, drift_tau_s: float, rng):
        self.noise_hpa, self.drift_hpa, self.tau_s = noise_hpa, drift_hpa, drift_tau_s
        self.rng = rng
        self.drift = rng.normal(0.0, drift_hpa)

    def measure(self, alt_amsl_m: float, dt_s: float) -> tuple[float, float]:
        """(pressure hPa, temperature °C) at the altitude, dt_s after the last sample."""
        z = self.rng.standard_normal(2)
        self.drift = float(
            gauss_markov(self.drift, math.exp(-dt_s / self.tau_s), self.drift_hpa * z[0])
        )
        p = isa_pressure_hpa(alt_amsl_m) + self.drift + self.noise_hpa * z[1]
        return p, isa_temperature_c(alt_amsl_m)
