"""Time-step convergence of the default gait: halving dt changes cycle time and duty factor by < 1 %; the
implicit ground damper at dt = 1 ms (where the explicit one is unstable) stays within 1 % of dt = 0.25 ms."""

from __future__ import annotations

import math

import pytest

from mjx_walker.experiments import walk
from mjx_walker.config.walker_config import load_config


@pytest.fixture(scope="module")
def gaits(default_config_path):
    out = {}
    for dt, damping in ((5e-4, "explicit"), (2.5e-4, "explicit"), (1e-3, "implicit")):
        cfg = load_config(default_config_path, {"sim.dt_s": dt, "walk.steady_cycles": 5,
                                                "sim.contact_damping": damping})
        m = walk.walk(cfg, reset="none", seconds=8.0, progress_bar=False, figures=False)
        assert m["outcome"] == "walking", f"dt {dt} {damping}: {m['outcome']} at {m['outcome_time_s']} s"
        out[(dt, damping)] = m
    return out


def _close(a, b, what):
    for key in ("cycle_s", "duty_factor", "speed_m_s"):
        assert math.isfinite(a[key]) and math.isfinite(b[key])
        assert abs(a[key] - b[key]) / b[key] < 0.01, f"{key}: {a[key]} ({what}) vs {b[key]} (0.25 ms)"


@pytest.mark.slow
def test_halving_dt_changes_cycle_and_duty_by_less_than_one_percent(gaits):
    _close(gaits[(5e-4, "explicit")], gaits[(2.5e-4, "explicit")], "dt 0.5 ms")


@pytest.mark.slow
def test_implicit_ground_damper_at_1_ms_stays_within_one_percent_of_0_25_ms(gaits):
    _close(gaits[(1e-3, "implicit")], gaits[(2.5e-4, "explicit")], "dt 1 ms, implicit damper")
