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
                "grf_peaks_bw", "ankle_gains_mgh", "reset", "touchdowns_per_stride", "outcome_time_s"):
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


_BAD_ARGUMENTS = [
    (("--seconds", "-1"), "--seconds"),
    (("--reset", "sometimes"), "--reset"),
    (("--set", "controller.kappa=-5"), "controller.kappa"),
    (("--set", "controller.kapa=5"), "controller.kapa"),
    (("--fixed-trunk", "--reset", "both"), "reset"),
]
# the fast tier runs a sample of these (each a CLI process); the slow tier runs them all
_FAST_BAD_ARGUMENTS = [2]


@pytest.mark.parametrize("args, field", [c if k in _FAST_BAD_ARGUMENTS else pytest.param(*c, marks=pytest.mark.slow)
                                     for k, c in enumerate(_BAD_ARGUMENTS)])
def test_bad_arguments_exit_2_naming_the_field(tmp_path, args, field):
    r = _cli("walk", "--seconds", "0.1", "--out", str(tmp_path / "x"), *args, cwd=tmp_path)
    assert r.returncode == 2
    assert field in r.stderr


@pytest.mark.slow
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


@pytest.mark.slow
def test_run_restarted_from_steady_state_reproduces_the_original(short_walk):
    """steady_state.npz is a complete restart point: continuing from it reproduces the original run."""
    import jax

    from mjx_walker.config import walker_config as config
    from mjx_walker.model import walker
    from mjx_walker.model.step import step
    from mjx_walker.experiments.walk import load_state

    cfg = config.load_config(short_walk / "config.toml")
    w = walker.make_walker(cfg)
    p = walker.params_from_config(cfg)
    s = load_state(short_walk / "steady_state.npz", w, p)
    z = np.load(short_walk / "trajectory.npz")
    t0 = float(np.load(short_walk / "steady_state.npz")["t"])
    remaining = z["t"][-1] - t0
    if remaining < 0.06:
        pytest.skip("the snapshot is at the end of the short run")
    every = int(round(float(z["t"][1] - z["t"][0]) / w.dt))
    n = 10 * every - int(s.step) % every  # land on a recorded sample
    f = jax.jit(lambda p, s: jax.lax.fori_loop(0, n, lambda i, s: step(w, p, s), s))
    s = f(p, jax.tree_util.tree_map(np.asarray, s))
    i = int(np.argmin(np.abs(z["t"] - (t0 + n * w.dt))))
    assert abs(z["t"][i] - (t0 + n * w.dt)) < 1e-9
    np.testing.assert_allclose(np.asarray(s.qpos), z["qpos"][i], atol=1e-9)


# --------------------------------------------------------------------------------------------------
# sweep, plot, resume after a real interrupt, the installed package
# --------------------------------------------------------------------------------------------------

import os  # noqa: E402
import signal  # noqa: E402
import time  # noqa: E402


def test_smoke_sweep_through_the_cli_and_plot_redraws_it(tmp_path):
    out = tmp_path / "smoke"
    r = _cli("sweep", "smoke", "--out", str(out), "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Failed to import warp" not in r.stdout + r.stderr
    summary = json.loads(r.stdout.splitlines()[0])
    assert summary["cases"] == 12 and summary["dtype"] == "float64"
    assert summary["total_s"] > summary["wall_s"] > 0  # the files are written after the rollout
    for f in ("results.nc", "boundaries.csv", "fig5.png"):
        assert (out / f).is_file(), f
    (out / "fig5.png").unlink()
    csv_before = (out / "boundaries.csv").read_text()
    r = _cli("plot", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (out / "fig5.png").is_file() and (out / "boundaries.csv").read_text() == csv_before
    r = _cli("sweep", "smoke", "--out", str(out), "--quiet", cwd=tmp_path)
    assert r.returncode == 2 and "--resume" in r.stderr  # a finished run is not silently redone


@pytest.mark.slow
def test_sigint_saves_progress_and_resume_finishes_identically(tmp_path):
    """Ctrl-C during the batched rollout: exit 130 with a checkpoint; --resume gives the arrays of an
    uninterrupted run of the same sweep."""
    from mjx_walker.io import results

    # 20 s of horizon: the rollout runs for several seconds, well past its first 1 s checkpoint (its
    # programs are compiled while the steady states run, so no compile lengthens the first chunk)
    args = ["sweep", "smoke", "--quiet", "--set", "horizon_s=20.0", "--set", "engine.checkpoint_s=1.0",
            "--set", "engine.chunk_s=0.25"]
    ref = tmp_path / "ref"
    r = _cli(*args, "--out", str(ref), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "int"
    # The child sets Python's own SIGINT handler first: a shell's background job (e.g. `pytest &`) inherits
    # SIGINT ignored, and Python then installs no KeyboardInterrupt handler (no preexec_fn: JAX's threads).
    boot = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from mjx_walker.cli import main; sys.exit(main(sys.argv[1:]))")
    proc = subprocess.Popen([sys.executable, "-c", boot, *args, "--out", str(out)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not (out / "checkpoint.npz").exists() and proc.poll() is None and time.time() - t0 < 600:
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 130, err
    assert "--resume" in err and (out / "checkpoint.npz").is_file() and not (out / "results.nc").exists()
    r = _cli(*args, "--out", str(out), "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    a, b = results.open_results(ref), results.open_results(out)
    assert b.attrs["resumed_at_chunk"] > 0
    for v in a.data_vars:
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)


_BAD_OPTIONS = [
    (("sweep", "smoke", "--out", "X", "--set", "horizon_s=-1"), "horizon_s = -1"),
    (("sweep", "smoke", "--out", "X", "--set", "controller.kappa=nan"), "\"controller.kappa\" = nan: must be a finite"),
    (("sweep", "nosuch", "--out", "X"), "sweep file not found"),
    (("modes", "CFG", "--settle", "nan"), "--settle = nan: must be a finite number in [0, 600] s"),
    (("modes", "CFG", "--settle", "-1"), "--settle = -1: allowed range is [0, 600] s"),
    (("modes", "CFG", "--settle", "1e9"), "--settle = 1000000000.0: allowed range is [0, 600] s"),
    (("modes", "CFG", "--settle", "inf"), "--settle = inf: must be a finite number"),
    (("modes", "CFG", "--seconds", "0"), "--seconds = 0.0: allowed range is (0, 3600] s"),
    (("walk", "--seconds", "0.0501"), "--seconds = 0.0501 s: must be a whole number of steps"),
    (("walk", "--seconds", "0.0025"), "must be a whole number of record intervals"),
    (("walk", "--set", "sim.record_interval_s=0.00501"), "sim.record_interval_s = 0.00501 s: must be a whole number"),
    (("walk", "--set", "outcome.stall_window_s=0.0001"), "outcome.stall_window_s = 0.0001 s: must be a whole number"),
    (("walk", "--set", "ground.contact_on_N=900"), "ground.contact_on_N = 900.0 N: must be below the body weight"),
    (("walk", "--set", "outcome.min_hip_height_m=0.9"), "must be below the standing hip height"),
    (("walk", "--set", "ground.heel_x_m=0.05"), "the heel point must not be in front of the ankle"),
    (("walk", "--set", "ground.heel_x_m=-0.25"), "the toe point must not be behind the ankle"),
    (("walk", "--set", "body.gravity_m_s2=0"), "body.gravity_m_s2 = 0.0: allowed range is (0, 20] m/s^2"),
    (("walk", "--set", "reference.n_harmonics=" + "9" * 400), "must be an integer in [1, 30]"),
    (("bench", "--batches", "0"), "--batches = 0: must be an integer in [1, 10000000]"),
    (("calibrate", "CALIB", "--out", "X", "--seeds", "8-1"), "--seeds"),
    (("response", "--out", "X", "--set", "steady.tolerance_pct=500"), "steady.tolerance_pct = 500: allowed range is (0, 100] %"),
    (("response", "--out", "X", "--set", "steady.bogus=1"), "unknown key 'steady.bogus'"),
]
# the fast tier runs a sample of these (each a CLI process); the slow tier runs them all
_FAST_BAD_OPTIONS = [0, 3, 12, 19]


@pytest.mark.parametrize("args, fragment", [c if k in _FAST_BAD_OPTIONS else pytest.param(*c, marks=pytest.mark.slow)
                                     for k, c in enumerate(_BAD_OPTIONS)])
def test_bad_options_exit_2_before_simulating(tmp_path, args, fragment):
    """Options outside the config are checked like config values (range, unit, exit 2), before anything runs."""
    args = [str(ROOT / "configs" / "default.toml") if a == "CFG" else
            str(ROOT / "configs" / "calibrate.toml") if a == "CALIB" else a for a in args]
    if args[0] == "walk":
        args = [*args, "--out", str(tmp_path / "w")]
    r = _cli(*args, cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert fragment in r.stderr, r.stderr[-2000:]
    assert "Traceback" not in r.stderr


def test_output_paths_are_checked_before_simulating(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    r = _cli("walk", "--seconds", "0.05", "--out", str(f), cwd=tmp_path)
    assert r.returncode == 2 and "exists and is not a directory" in r.stderr
    r = _cli("modes", str(ROOT / "configs" / "default.toml"), "--out", str(tmp_path), cwd=tmp_path)
    assert r.returncode == 2 and "is a directory" in r.stderr
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):  # root ignores permissions
            pytest.skip("running as root: an unwritable folder cannot be made")
        r = _cli("walk", "--seconds", "0.05", "--out", str(locked / "w"), cwd=tmp_path)
        assert r.returncode == 2 and "cannot write" in r.stderr
    finally:
        locked.chmod(0o700)


def test_ablate_refuses_an_incomplete_base_config(tmp_path):
    text = (ROOT / "configs" / "substitute_gains.toml").read_text()
    base = "\n".join(l for l in text.splitlines() if not l.startswith("kz_N_m"))
    p = tmp_path / "base.toml"
    p.write_text(base)
    r = _cli("ablate", str(p), str(ROOT / "configs" / "default.toml"), "--seconds", "1", cwd=tmp_path)
    assert r.returncode == 2 and "missing key 'ground.kz_N_m'" in r.stderr
    p.write_text((ROOT / "configs" / "substitute_gains.toml").read_text() + "\n[extra]\nx = 1\n")
    r = _cli("ablate", str(p), str(ROOT / "configs" / "default.toml"), "--seconds", "1", cwd=tmp_path)
    assert r.returncode == 2 and "unknown key 'extra'" in r.stderr


@pytest.mark.slow
def test_non_editable_install_finds_its_configs_and_sweeps(tmp_path):
    """A wheel (what `pip install .` installs) carries configs/ and sweeps/; run from elsewhere it finds them."""
    wheel = tmp_path / "wheel"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheel), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    import zipfile

    site = tmp_path / "site"
    zf = zipfile.ZipFile(next(wheel.glob("*.whl")))
    # every shipped walker config and sweep (subfolders included) is in the wheel
    shipped = {f"mjx_walker/configs/{q.relative_to(ROOT / 'configs').as_posix()}" for q in (ROOT / "configs").rglob("*.toml")}
    shipped |= {f"mjx_walker/sweeps/{q.name}" for q in (ROOT / "sweeps").glob("*.toml")}
    missing = sorted(shipped - set(zf.namelist()))
    assert not missing, missing
    zf.extractall(site)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code = ("import mjx_walker, json; from mjx_walker import config, sweep; p = config.default_config_path(); "
            "s = sweep.load('smoke'); print(json.dumps([mjx_walker.__file__, str(p), str(s.path), "
            "str(config.resolve_config('calibration/stage3_best'))]))")
    env = dict(os.environ, PYTHONPATH=str(site))
    r = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    mod, cfg, sw, stage = json.loads(r.stdout.strip().splitlines()[-1])
    for path in (mod, cfg, sw, stage):
        assert str(site) in path, path
    r = subprocess.run([sys.executable, "-m", "mjx_walker.cli", "walk", "--seconds", "0.05", "--out", "w", "--quiet",
                        "--no-figures"], cwd=elsewhere, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (elsewhere / "w" / "metrics.json").is_file()


def test_compile_cache_goes_where_asked_and_can_be_switched_off(tmp_path, monkeypatch):
    import jax

    from mjx_walker import cli

    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "")
        monkeypatch.setenv("MJX_WALKER_CACHE_DIR", "0")
        jax.config.update("jax_compilation_cache_dir", None)
        cli._compile_cache()
        assert jax.config.jax_compilation_cache_dir is None  # off
        monkeypatch.setenv("MJX_WALKER_CACHE_DIR", str(tmp_path / "xla"))
        cli._compile_cache()
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "xla") and (tmp_path / "xla").is_dir()
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))  # JAX's own setting wins
        jax.config.update("jax_compilation_cache_dir", None)
        cli._compile_cache()
        assert jax.config.jax_compilation_cache_dir is None
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
