"""End-to-end CLI runs: a short walk writes every file with honest metrics; bad input exits 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "mjx_walker.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=900)


@pytest.fixture(scope="module")
def short_walk(tmp_path_factory):
    out = tmp_path_factory.mktemp("walk")
    r = _cli("walk", "--config", str(ROOT / "configs" / "default.toml"), "--seconds", "1.5", "--out", str(out),
             "--quiet", cwd=out)
    assert r.returncode == 0, r.stderr
    return out


def test_walk_writes_every_output(short_walk):
    """metrics.json, trajectory.npz, steady_state.npz, both figures and the resolved config exist."""
    for f in ("metrics.json", "trajectory.npz", "steady_state.npz", "fig3_stick.png", "fig4_comparison.png",
              "config.toml"):
        assert (short_walk / f).stat().st_size > 0, f


def test_walk_metrics_are_consistent_with_the_trajectory(short_walk):
    """The metrics describe the recorded run: duration, outcome flags, gains, events inside the run."""
    m = json.loads((short_walk / "metrics.json").read_text())
    z = np.load(short_walk / "trajectory.npz")
    for key in ("fell", "unstable", "seconds", "cycle_s", "duty_factor", "speed_m_s", "stride_m", "rms_deg",
                "grf_peaks_bw", "ankle_gains_mgh", "reset", "touchdowns_per_stride"):
        assert key in m, key
    assert set(m["rms_deg"]) == {"hip", "knee", "ankle"}
    assert set(m["ankle_gains_mgh"]) == {"flexion_double", "extension_double", "flexion_single", "extension_single"}
    assert m["reset"] == "none" and not m["unstable"]
    assert m["seconds"] == pytest.approx(z["t"][-1], abs=1e-9)
    assert m["fell"] == (int(z["outcome"][-1]) == 1)
    assert np.all(np.diff(z["t"]) > 0)
    assert z["joint_angles"].shape == (z["t"].size, 2, 3) and z["grf"].shape == (z["t"].size, 2, 2)
    # The walker starts at right heel contact and lands within the run: right-foot events are recorded.
    assert z["right_hc_t"].size >= 1 and np.all(z["right_hc_t"] <= z["t"][-1])
    # Body weight is carried: mean total vertical GRF over the run is within 30 % of M g.
    fz = z["grf"][:, :, 1].sum(1)
    assert abs(fz.mean() / float(z["body_weight_N"]) - 1.0) < 0.3


def test_steady_state_restarts_the_run(short_walk):
    """steady_state.npz holds a right heel-contact state from which a run continues (same step physics)."""
    s = np.load(short_walk / "steady_state.npz")
    z = np.load(short_walk / "trajectory.npz")
    assert bool(s["in_contact"][0])  # right foot just landed
    t = float(s["t"])
    # It is the state one step after the last heel contact was detected (the event's time is that of
    # the state whose ground force crossed the threshold).
    assert t == pytest.approx(z["right_hc_t"].max() + float(z["dt"]), abs=1e-9)


@pytest.mark.parametrize("args, field", [
    (("--seconds", "-1"), "--seconds"),
    (("--reset", "sometimes"), "--reset"),
    (("--set", "controller.kappa=-5"), "controller.kappa"),
    (("--set", "controller.kapa=5"), "controller.kapa"),
    (("--fixed-trunk", "--reset", "both"), "reset"),
])
def test_bad_arguments_exit_2_naming_the_field(tmp_path, args, field):
    r = _cli("walk", "--seconds", "0.1", "--out", str(tmp_path / "x"), *args, cwd=tmp_path)
    assert r.returncode == 2
    assert field in r.stderr


def test_reset_mode_walk_counts_after_settling_and_measures_speed_from_the_trajectory(tmp_path):
    """With a reset mode, the counted seconds start after settling, and the speed is the hip's own
    displacement over the steady window (regression: window and events in the same time base)."""
    out = tmp_path / "both"
    r = _cli("walk", "--config", str(ROOT / "configs" / "default.toml"), "--reset", "both", "--seconds", "3",
             "--set", "walk.settle_s=2.0", "--set", "walk.steady_cycles=2", "--out", str(out), "--quiet",
             "--no-figures", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    z = np.load(out / "trajectory.npz")
    assert m["reset"] == "both" and m["settle_s"] == 2.0
    assert m["seconds"] == pytest.approx(z["t"][-1] - 2.0, abs=1e-9)
    t0, t1 = m["steady_window_s"]
    assert t0 >= 2.0 - 1e-9 and t1 <= z["t"][-1] + 1e-9
    x = z["hip"][:, 0]
    speed = (np.interp(t1, z["t"], x) - np.interp(t0, z["t"], x)) / (t1 - t0)
    # (the stick points are the kinematics at the start of each recorded step, qpos at its end: 1e-3)
    assert m["speed_m_s"] == pytest.approx(speed, rel=1e-3)
    assert all(t0 - 1e-9 <= t <= t1 + 1e-9 for t in z["right_hc_t"] if t0 <= t <= t1)


def test_run_restarted_from_steady_state_reproduces_the_original(short_walk):
    """steady_state.npz is a complete restart point: continuing from it reproduces the original run."""
    import jax
    import jax.numpy as jnp

    from mjx_walker import config, model, rollout
    from mjx_walker.walk import load_snapshot

    cfg = config.load_config(short_walk / "config.toml")
    w = model.make_walker(cfg)
    p = model.params_from_config(cfg)
    snap = load_snapshot(short_walk / "steady_state.npz")
    s = rollout.state_from_snapshot(w, p, jax.tree_util.tree_map(jnp.asarray, snap))
    z = np.load(short_walk / "trajectory.npz")
    t0 = float(np.load(short_walk / "steady_state.npz")["t"])
    remaining = z["t"][-1] - t0
    if remaining < 0.06:
        pytest.skip("the snapshot is at the end of the short run")
    every = int(round(float(z["t"][1] - z["t"][0]) / w.dt))
    n = 10 * every - int(snap.step) % every  # land on a recorded sample

    f = jax.jit(lambda p, s: jax.lax.fori_loop(0, n, lambda i, s: model.step(w, p, s), s))
    s = f(p, s)
    i = int(np.argmin(np.abs(z["t"] - (t0 + n * w.dt))))
    assert abs(z["t"][i] - (t0 + n * w.dt)) < 1e-9
    np.testing.assert_allclose(np.asarray(s.data.qpos), z["qpos"][i], atol=1e-9)
