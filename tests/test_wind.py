"""Statistics, shape and seeding of the wind model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perch.sim.wind import Gust, Wind, WindConfig, WindConfigError


def series(config: WindConfig, dt_s: float, n: int, seed: int) -> np.ndarray:
    wind = Wind(config, dt_s, np.random.default_rng(seed))
    return np.array([wind.step() for _ in range(n)])


def test_calm_by_default() -> None:
    assert np.all(series(WindConfig(), 0.1, 100, 0) == 0.0)


def test_mean_and_std_match_the_configuration_over_a_long_run() -> None:
    config = WindConfig(speed_m_s=5.0, direction_deg=30.0, turbulence_std_m_s=1.0,
                        turbulence_time_s=2.0, vertical_std_ratio=0.5)
    w = series(config, 0.05, 60_000, seed=1)  # 3000 s, about 750 correlation times
    d = math.radians(30.0)
    assert w.mean(axis=0) == pytest.approx((5 * math.cos(d), 5 * math.sin(d), 0.0), abs=0.1)
    along = w[:, :2] @ np.array([math.cos(d), math.sin(d)])
    across = w[:, :2] @ np.array([-math.sin(d), math.cos(d)])
    assert np.std(along) == pytest.approx(1.0, rel=0.08)
    assert np.std(across) == pytest.approx(1.0, rel=0.08)
    assert np.std(w[:, 2]) == pytest.approx(0.5, rel=0.08)
    # First-order correlation: exp(-1) one correlation time apart.
    u = along - along.mean()
    lag = round(2.0 / 0.05)
    assert np.mean(u[:-lag] * u[lag:]) / np.var(u) == pytest.approx(math.exp(-1.0), abs=0.08)


def test_statistics_do_not_depend_on_the_time_step() -> None:
    config = WindConfig(turbulence_std_m_s=2.0, turbulence_time_s=0.5)
    coarse = series(config, 0.1, 20_000, seed=2)
    fine = series(config, 1.0 / 240.0, 20_000, seed=2)  # 83 s, 170 correlation times
    assert np.std(coarse[:, 0]) == pytest.approx(2.0, rel=0.08)
    assert np.std(fine[:, 0]) == pytest.approx(2.0, rel=0.15)


def test_same_seed_same_series_other_seed_other_series() -> None:
    config = WindConfig(speed_m_s=3.0, turbulence_std_m_s=0.8)
    a, b, c = (series(config, 1 / 240, 2000, s) for s in (4, 4, 5))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_discrete_gust_is_one_minus_cosine() -> None:
    gust = Gust(start_s=2.0, duration_s=1.0, peak_m_s=4.0, direction_deg=90.0,
                vertical_peak_m_s=-1.0)
    config = WindConfig(speed_m_s=1.0, gusts=(gust,))
    w = series(config, 0.01, 400, seed=0)
    t = 0.01 * np.arange(1, 401)
    peak = int(np.argmin(np.abs(t - 2.5)))
    assert w[peak] == pytest.approx((1.0, 4.0, -1.0), abs=1e-9)
    quarter = int(np.argmin(np.abs(t - 2.25)))
    assert w[quarter, 1] == pytest.approx(2.0, abs=1e-9)
    outside = (t <= 2.0) | (t >= 3.0)
    assert np.allclose(w[outside], (1.0, 0.0, 0.0))


def test_config_validation_and_from_dict() -> None:
    with pytest.raises(WindConfigError, match="speed_m_s"):
        WindConfig(speed_m_s=-1.0)
    with pytest.raises(WindConfigError, match="turbulence_time_s"):
        WindConfig(turbulence_time_s=0.0)
    with pytest.raises(WindConfigError, match="gust_speed"):
        WindConfig.from_dict({"gust_speed": 3.0})
    with pytest.raises(WindConfigError, match="wind gust 0"):
        WindConfig.from_dict({"gusts": [{"start_s": 1.0, "peak": 2.0}]})
    config = WindConfig.from_dict({"speed_m_s": 5.0, "direction_deg": 90.0, "gusts": [
        {"start_s": 10.0, "duration_s": 2.0, "peak_m_s": 3.0}]})
    assert config.mean_w == pytest.approx((0.0, 5.0, 0.0))
    assert config.gusts == (Gust(10.0, 2.0, 3.0),)
    with pytest.raises(ValueError, match="dt_s"):
        Wind(config, 0.0, np.random.default_rng(0))
