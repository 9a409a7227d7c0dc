"""Dryden turbulence against MIL-F-8785C: σ and correlation length; gust shape."""

import numpy as np
import pytest

from tetherlab.config import GustSection
from tetherlab.world.wind import DrydenTurbulence, dryden_low_altitude, gust_velocity


def test_low_altitude_scales():
    # At 20 ft: σ_w = 0.1 W20, L_w = 20 ft, σ_u = σ_w / (0.177 + 0.000823*20)^0.4
    sigma, length = dryden_low_altitude(20 * 0.3048, 10.0)
    assert sigma[2] == pytest.approx(1.0)
    assert sigma[0] == pytest.approx(1.0 / (0.177 + 0.000823 * 20) ** 0.4)
    assert length[2] == pytest.approx(20 * 0.3048)
    assert length[0] == pytest.approx(20 / (0.177 + 0.000823 * 20) ** 1.2 * 0.3048)


def test_turbulence_statistics():
    dt = 0.01
    turb = DrydenTurbulence(8.0, 10.0, [5.0, 0.0, 0.0], dt, np.random.default_rng(3))
    x = np.array([turb.step() for _ in range(200_000)])  # 2000 s
    np.testing.assert_allclose(x.std(axis=0), turb.sigma, rtol=0.1)
    # u is first order: its autocorrelation at lag τ = L/V is e^-1.
    lag = int(round(turb.length[0] / turb.airspeed / dt))
    u = x[:, 0] - x[:, 0].mean()
    rho = (u[:-lag] @ u[lag:]) / (u @ u)
    assert rho == pytest.approx(np.exp(-1), abs=0.08)


def test_turbulence_is_seeded():
    a = DrydenTurbulence(5.0, 10.0, [3.0, 1.0, 0.0], 0.01, np.random.default_rng(1))
    b = DrydenTurbulence(5.0, 10.0, [3.0, 1.0, 0.0], 0.01, np.random.default_rng(1))
    assert np.array_equal([a.step() for _ in range(50)], [b.step() for _ in range(50)])


def test_gust_shape():
    g = [GustSection(start_s=1.0, duration_s=2.0, peak_m_s=[4.0, 0.0, -2.0])]
    assert np.allclose(gust_velocity(0.5, g), 0)
    assert np.allclose(gust_velocity(2.0, g), [4.0, 0.0, -2.0])  # the peak mid-gust
    assert np.allclose(gust_velocity(1.5, g), [2.0, 0.0, -1.0])
    assert np.allclose(gust_velocity(3.5, g), 0)
