"""Time-step convergence of the default gait: halving dt changes cycle time and duty factor by < 1 %."""

from __future__ import annotations

import math

import pytest

from mjx_walker import walk
from mjx_walker.config import load_config


@pytest.mark.slow
def test_halving_dt_changes_cycle_and_duty_by_less_than_one_percent(default_config_path):
    out = {}
    for dt in (5e-4, 2.5e-4):
        cfg = load_config(default_config_path, {"sim.dt_s": dt, "walk.steady_cycles": 5})
        m = walk.walk(cfg, reset="none", seconds=8.0, progress_bar=False, figures=False)
        assert m["outcome"] == "walking", f"dt {dt}: {m['outcome']} at {m['outcome_time_s']} s"
        out[dt] = m
    a, b = out[5e-4], out[2.5e-4]
    for key in ("cycle_s", "duty_factor"):
        assert math.isfinite(a[key]) and math.isfinite(b[key])
        assert abs(a[key] - b[key]) / b[key] < 0.01, f"{key}: {a[key]} (dt 0.5 ms) vs {b[key]} (0.25 ms)"
