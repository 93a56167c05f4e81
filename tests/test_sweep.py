"""Sweeps (paper Sec. 4.2, Fig. 5): sweep files, cases, boundaries, and whole runs of the smoke sweep.

One smoke sweep (2 modes x 2 timings x 3 magnitudes, 2 s horizon, float64) is run once per module
and reused; a second, multi-walker sweep checks parameter axes and configs inside one batch.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mjx_walker.config import walker_config as config
from mjx_walker import engine
from mjx_walker.io import results
from mjx_walker.config import schema
from mjx_walker.experiments import sweep
from mjx_walker.model import walker
from mjx_walker.config.walker_config import ConfigError
from mjx_walker.model.state import Outcome

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "sweeps" / "smoke.toml"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    sw = sweep.load(SMOKE)
    ds = sweep.run(sw, out, progress_bar=False)
    return sw, out, ds


# --------------------------------------------------------------------------------------------------
# sweep files
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("path", sorted((ROOT / "sweeps").glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_sweeps_load(path):
    sw = sweep.load(path)
    assert sw.n_cases >= 1 and sw.dims[:1] == ("config",)


def test_fig5_sweep_is_the_papers_experiment():
    """All four modes, timings every <= 5 %, magnitudes every <= 5 N of both signs, 0.1 s, 30 s, >= 16,000 cases."""
    sw = sweep.load("fig5")
    s = sw.spec
    assert s.modes == ("none", "contact", "off", "both") and s.duration_s == 0.1 and s.horizon_s == 30.0
    assert max(np.diff(s.timing_pct)) <= 5 and max(np.diff(s.magnitude_N)) <= 5
    assert min(s.magnitude_N) < 0 < max(s.magnitude_N) and 0.0 in s.magnitude_N
    assert sw.n_cases >= 16000


def test_human_delays_sweep_scales_the_human_walkers_own_sigma():
    """sweeps/human_delays.toml writes sigma as numbers: they must stay 1, 2 and 4 times configs/human_nodelay.toml's."""
    sigma = config.load_config(ROOT / "configs" / "human_nodelay.toml").controller.sigma
    spec = sweep.load("human_delays").spec
    factors = sorted({round(v.overrides["controller.sigma"] / sigma, 9) for v in spec.variant})
    assert factors == [1.0, 2.0, 4.0]


def test_the_delay_ensemble_sweep_maps_every_shipped_delay_walker():
    """sweeps/fig5_human_delays_ensemble.toml maps configs/human.toml and every walker of configs/human_delays/."""
    shipped = ["human"] + [f"human_delays/{p.stem}" for p in sorted((ROOT / "configs" / "human_delays").glob("*.toml"))]
    assert sorted(sweep.load("fig5_human_delays_ensemble").spec.config) == sorted(shipped)


def _mutated(tmp_path, edit, name="s.toml"):
    text = SMOKE.read_text()
    text = edit(text)
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("edit, fragment", [
    (lambda t: t.replace("horizon_s = 2.0", "horizn_s = 2.0"), "unknown key 'horizn_s'; did you mean 'horizon_s'"),
    (lambda t: t.replace("horizon_s = 2.0", 'horizon_s = "long"'), "horizon_s = 'long': must be a number"),
    (lambda t: t.replace("horizon_s = 2.0", "horizon_s = -2.0"), "horizon_s = -2.0: allowed range is (0, 3600] s"),
    (lambda t: t.replace("horizon_s = 2.0", "horizon_s = 2.0001"), "horizon_s = 2.0001 s: must be a whole number of steps"),
    (lambda t: t.replace("timing_pct = [0, 50]", "timing_pct = []"), "timing_pct = []: must list at least one value"),
    (lambda t: t.replace("timing_pct = [0, 50]", "timing_pct = [50, 0]"), "timing_pct = [50.0, 0.0]: must be strictly increasing"),
    (lambda t: t.replace("timing_pct = [0, 50]", "timing_pct = { start = 50, stop = 0, step = 5 }"),
     "stop = 0 is below start = 50 (an inverted range)"),
    (lambda t: t.replace("timing_pct = [0, 50]", "timing_pct = { start = 0, stop = 52, step = 5 }"),
     "stop = 52 is not start + k * step"),
    (lambda t: t.replace("timing_pct = [0, 50]", "timing_pct = { start = 0, stop = 50 }"), "missing key 'timing_pct.step'"),
    (lambda t: t.replace("timing_pct = [0, 50]", "timing_pct = [0, 100]"), "each must be below 100 %"),
    (lambda t: t.replace('modes = ["none", "both"]', 'modes = ["none", "bothh"]'), "did you mean 'both'"),
    (lambda t: t.replace('modes = ["none", "both"]', 'modes = "none"'), "must be a list of strings"),
    (lambda t: t.replace('config = "default"', 'config = "defualt"'), "did you mean 'default'"),
    (lambda t: t + '\n[[axis]]\nkey = "body.mass_kg"\nvalues = [50, 60]\n', "defines the compiled model"),
    (lambda t: t + '\n[[axis]]\nkey = "controller.kapa"\nvalues = [50, 60]\n', "did you mean 'kappa'"),
    (lambda t: t + '\n[[axis]]\nkey = "controller.kappa"\nvalues = [-5]\n', "(controller.kappa) = -5.0: allowed range is [0, 10000]"),
    (lambda t: t + '\n[[axis]]\nkey = "push.force_N"\nvalues = [5]\n', "use magnitude_N / timing_pct"),
    (lambda t: t.replace('"outcome.stall_window_s" = 1.0', '"outcome.stall_windw_s" = 1.0'), "did you mean 'stall_window_s'"),
    (lambda t: t.replace('"outcome.stall_window_s" = 1.0', '"outcome.stall_window_s" = 1.0001'),
     "outcome.stall_window_s = 1.0001 s: must be a whole number of steps"),
    (lambda t: t.replace("[steady]", "[stedy]"), "unknown key 'stedy'; did you mean 'steady'"),
    (lambda t: t.replace("settle_s = 2.0", "settle_s = nan"), "must be a finite number"),
    (lambda t: t.replace("strides = 2", "strides = 2.5"), "steady.strides = 2.5: must be an integer in [2, 100]"),
    (lambda t: t + "\n[[variant]]\nname = \"a\"\n[[variant]]\nname = \"a\"\n", "'a' is given twice"),
    (lambda t: t + "\n[engine]\nchunk_s = 0\n", "engine.chunk_s = 0: allowed range is [0.001, 10] s"),
    # options removed in 0.5 (they measured no gain) are unknown keys now, not silently ignored
    (lambda t: t + "\n[engine]\nhost_below = 64\n", "unknown key 'engine.host_below'"),
    (lambda t: t + "\n[engine]\nlean_steady = true\n", "unknown key 'engine.lean_steady'"),
])
def test_bad_sweep_files_are_rejected_naming_the_field(tmp_path, edit, fragment):
    with pytest.raises(ConfigError) as exc:
        sweep.load(_mutated(tmp_path, edit))
    assert fragment in str(exc.value)


def test_unreadable_sweep_files_are_config_errors(tmp_path):
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe\x00garbage\x80")
    with pytest.raises(ConfigError, match="not a UTF-8 text file"):
        sweep.load(p)
    p.write_text("modes = [\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        sweep.load(p)
    with pytest.raises(ConfigError, match="sweep file not found"):
        sweep.load(tmp_path / "nope.toml")


def test_ranges_expand_inclusively():
    meta = {"kind": "grid", "lo": -1e4, "hi": 1e4, "unit": "N", "max_len": 1000}
    assert schema.check_value("m", {"start": -10, "stop": 10, "step": 5}, meta) == (-10.0, -5.0, 0.0, 5.0, 10.0)
    assert schema.check_value("m", {"start": 0, "stop": 97.5, "step": 2.5}, meta)[-1] == 97.5
    assert schema.check_value("m", [1, 2.5], meta) == (1.0, 2.5)


def test_command_line_sets_reach_sweep_and_walker_keys():
    sw = sweep.load(SMOKE, ["horizon_s=1.5", "steady.settle_s=1.0", "controller.kappa=180"])
    assert sw.spec.horizon_s == 1.5 and sw.spec.steady.settle_s == 1.0
    assert sw.variants[0].controller.kappa == 180.0
    with pytest.raises(ConfigError, match="kappa"):
        sweep.load(SMOKE, ["controller.kappa=-1"])


# --------------------------------------------------------------------------------------------------
# boundaries
# --------------------------------------------------------------------------------------------------

def _ds(outcomes, mags):
    import xarray as xr

    o = np.asarray(outcomes, np.int8)[None, None, None, :]
    return xr.Dataset({"outcome": (("config", "mode", "timing_pct", "magnitude_N"), o),
                       "baseline_ok": (("config", "mode", "timing_pct", "magnitude_N"), np.ones_like(o))},
                      coords={"config": ["w"], "mode": ["none"], "timing_pct": [30.0], "magnitude_N": mags})


W, F, U, S = Outcome.WALKING, Outcome.FELL, Outcome.UNSTABLE, Outcome.STALLED


@pytest.mark.parametrize("outcomes, lower, upper, flags", [
    ([F, W, W, W, W, F], -10.0, 10.0, dict(lower_contiguous=True, upper_contiguous=True, lower_bracketed=True,
                                           upper_bracketed=True)),
    ([F, W, W, W, F, W], -10.0, 5.0, dict(upper_contiguous=False, upper_bracketed=False)),  # edge survived
    ([W, W, W, W, W, W], -15.0, 15.0, dict(lower_bracketed=False, upper_bracketed=False)),
    ([F, U, W, W, S, F], -5.0, 5.0, dict(n_unstable=1, n_stalled=1, lower_bracketed=True)),
    ([F, F, W, W, F, F], -5.0, 5.0, dict()),
])
def test_boundaries_are_the_largest_pushes_survived_contiguously(outcomes, lower, upper, flags):
    mags = [-15.0, -10.0, -5.0, 5.0, 10.0, 15.0]
    row, = results.boundaries(_ds(outcomes, mags))
    assert (row["lower_N"], row["upper_N"]) == (lower, upper)
    for k, v in flags.items():
        assert row[k] == v, k


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([int(W), int(F), int(U), int(S)]), min_size=1, max_size=12),
       st.lists(st.sampled_from([int(W), int(F), int(U), int(S)]), max_size=6), st.randoms(use_true_random=False))
def test_a_limit_is_the_last_survival_of_the_walk_out_from_zero(side, other, rng):
    """One side's outcomes from the smallest push out: the limit is the push before the first non-walking
    one (0 if that is the first; the largest if none), the fail the first non-walking one; contiguous if none
    walks after it; bracketed if one failed and the largest fell or stalled. Both sides, the pushes tried in
    any order, with the other side's and an unpushed case beside them (which must not count)."""
    from mjx_walker.analysis import limits

    mags = 5.0 * np.arange(1, len(side) + 1)
    walked = [o == W for o in side]
    first = walked.index(False) if False in walked else None
    limit = float(mags[-1]) if first is None else (float(mags[first - 1]) if first else 0.0)
    fail = np.nan if first is None else float(mags[first])
    contiguous, bracketed = first is None or not any(walked[first:]), first is not None and side[-1] in (F, S)
    for sign in (+1, -1):
        m = np.concatenate([sign * mags, -sign * 7.0 * np.arange(1, len(other) + 1), [0.0]])
        o = np.asarray(list(side) + list(other) + [int(F)], np.int8)
        order = list(range(m.size))
        rng.shuffle(order)
        got = limits._limit(m[order], o[order], sign)
        assert got["limit"] == sign * limit and got["contiguous"] == contiguous and got["bracketed"] == bracketed
        assert (np.isnan(got["fail"]) and np.isnan(fail)) or got["fail"] == sign * fail


def test_nothing_survived_on_a_side_is_a_zero_limit():
    row, = results.boundaries(_ds([F, F, W, F], [-10.0, -5.0, 0.0, 5.0]))
    assert row["lower_N"] == 0.0 and row["upper_N"] == 0.0 and row["lower_bracketed"]


# --------------------------------------------------------------------------------------------------
# cases and whole runs
# --------------------------------------------------------------------------------------------------

def test_cases_start_from_their_modes_steady_state(smoke):
    """Onsets are % of each mode's own steady cycle after its heel contact; one control per mode."""
    sw, out, ds = smoke
    st = results.load_steady(out / "steady.npz", ds.attrs["fingerprint"])
    cases = sweep.make_cases(sw, st)
    n_modes = len(sw.spec.modes)
    assert cases.n_grid == sw.n_cases and len(cases.steady_of) == sw.n_cases + n_modes
    p = cases.p
    for i in range(cases.n_grid):
        row = cases.steady_of[i]
        mode = sw.spec.modes[row % n_modes]
        ti = (i // len(sw.spec.magnitude_N)) % len(sw.spec.timing_pct)
        T = st.cycle_s[row]
        assert int(p.reset_mode[i]) == config.RESET_MODES.index(mode)
        assert int(p.push_start[i]) == int(st.state.step[row]) + round(sw.spec.timing_pct[ti] / 100 * T / sw.dt)
        assert int(p.push_steps[i]) == round(0.1 / sw.dt)
        assert int(p.stop_step[i]) == int(p.push_start[i]) + round(sw.spec.horizon_s / sw.dt)
        np.testing.assert_array_equal(cases.s.qpos[i], st.state.qpos[row])
        assert float(p.push_force[i]) == sw.spec.magnitude_N[i % len(sw.spec.magnitude_N)]
        for k in range(3):  # the orbit around the comparison point, of the case's own (variant, mode)
            np.testing.assert_array_equal(p.orbit_q[i][k], np.asarray(st.orbit_state[k].qpos)[row])
    assert np.all(p.push_force[cases.n_grid:] == 0) and np.all(p.push_steps[cases.n_grid:] == 0)
    assert np.all(p.orbit_strides[cases.n_grid:] == 0)  # a control is never accepted early
    assert np.all(p.orbit_strides[:cases.n_grid] == (sw.spec.acceptance.strides if sw.spec.engine.accept_on_orbit else 0))
    assert np.allclose(ds["onset_pct"].sel(timing_pct=50.0).values, 50.0, atol=0.1)


def test_smoke_run_writes_labelled_results(smoke):
    sw, out, ds = smoke
    for f in ("results.nc", "boundaries.csv", "fig5.png", "steady.npz", "sweep.toml"):
        assert (out / f).stat().st_size > 0, f
    assert not (out / "checkpoint.npz").exists()
    assert ds["outcome"].dims == ("config", "mode", "timing_pct", "magnitude_N")
    assert list(ds["mode"].values) == ["none", "both"]
    for k in ("mjx_walker_version", "jax_version", "mujoco_version", "device", "dtype", "wall_s", "compile_s",
              "run_s", "sweep_toml", "config_toml_0"):
        assert k in ds.attrs, k
    assert ds.attrs["dtype"] == "float64"
    again = results.open_results(out)  # one call opens it
    np.testing.assert_array_equal(again["outcome"].values, ds["outcome"].values)
    # The unpushed case walks; its phase shift against the unpushed control is 0 where it ends on the
    # control's step (the latest timing) and within the steady cycle's error elsewhere (smoke: 3 s steady).
    zero = ds.sel(magnitude_N=0.0)
    assert (zero["outcome"].values == Outcome.WALKING).all() and (ds["baseline_ok"].values == 1).all()
    assert np.all(zero["phase_shift_pct"].sel(timing_pct=50.0).values == 0.0)
    assert np.all(np.abs(zero["phase_shift_pct"].values) < 1.0)
    # Contact times are after the onset and within 5 s; survivors stepped on after the push.
    ct = ds["contact_times_s"].values
    assert np.nanmin(ct) > 0 and np.nanmax(ct) <= 5.0
    assert (ds["strides_after_push"].values[ds["survived"].values == 1] >= 1).all()
    csv_rows = (out / "boundaries.csv").read_text().splitlines()
    assert csv_rows[0].startswith("config,mode,timing_pct,lower_N,upper_N")
    assert len(csv_rows) == 1 + 2 * 2


@pytest.mark.slow
def test_batched_cases_equal_cases_run_one_by_one(smoke):
    """The sweep's batched rollout gives each case the outcome and state it gets alone (float64)."""
    sw, out, ds = smoke
    st = results.load_steady(out / "steady.npz", ds.attrs["fingerprint"])
    cases = sweep.make_cases(sw, st)
    w = walker.make_walker(sw.variants[0])
    steps = int(cases.onset_steps.max()) + cases.horizon_steps
    flat = ds["outcome"].values.reshape(-1)
    for i in (0, 4, 9):
        one = lambda x: np.asarray(x)[i:i + 1]
        res = engine.rollout(w, jax.tree_util.tree_map(one, cases.p), jax.tree_util.tree_map(one, cases.s), steps,
                             chunk_steps=1000)
        assert int(res.state.outcome[0]) == int(flat[i])
        t = (int(res.state.outcome_step[0]) - int(cases.p.push_start[i])) * sw.dt if flat[i] else np.nan
        np.testing.assert_allclose(t, ds["outcome_time_s"].values.reshape(-1)[i], equal_nan=True)
        np.testing.assert_allclose(float(res.state.tally.min_hat_z[0]), ds["min_hat_height_m"].values.reshape(-1)[i],
                                   rtol=0, atol=1e-9)


def test_interrupted_sweep_resumes_to_the_same_results(smoke, tmp_path):
    """Interrupted after one chunk, resumed: the result arrays equal the uninterrupted run's. A finished
    run is never recomputed."""
    sw, out, ds = smoke
    d = tmp_path / "run"
    with pytest.raises(engine.RolloutInterrupted):
        sweep.run(sw, d, progress_bar=False, interrupt_after_chunks=1)
    assert (d / "checkpoint.npz").is_file() and (d / "steady.npz").is_file() and not (d / "results.nc").exists()
    with pytest.raises(ConfigError, match="--resume"):
        sweep.run(sw, d, progress_bar=False)
    ds2 = sweep.run(sw, d, resume=True, progress_bar=False)
    assert ds2.attrs["resumed_at_chunk"] == 1
    for v in ds.data_vars:
        np.testing.assert_array_equal(ds2[v].values, ds[v].values, err_msg=v)
    with pytest.raises(ConfigError, match="finished sweep"):
        sweep.run(sw, d, progress_bar=False)
    msgs = []
    sweep.run(sw, d, resume=True, progress_bar=False, log=msgs.append)
    assert any("nothing simulated" in m for m in msgs)


@pytest.fixture(scope="module")
def multi(smoke, tmp_path_factory):
    """The smoke grid over two configs (the same walker twice) and a kappa axis, in one batch."""
    out = tmp_path_factory.mktemp("multi")
    text = SMOKE.read_text().replace('config = "default"', f'config = ["default", "{ROOT / "configs" / "default.toml"}"]')
    text += '\n[[axis]]\nkey = "controller.kappa"\nvalues = [120.0, 190.0]\n'
    p = out / "multi.toml"
    p.write_text(text)
    sw = sweep.load(p)
    return sw, sweep.run(sw, out / "run", progress_bar=False)


@pytest.mark.slow
def test_several_configs_in_one_sweep_equal_separate_sweeps(smoke, multi):
    _, _, ds = smoke
    sw, dm = multi
    assert dm["outcome"].dims == ("config", "controller.kappa", "mode", "timing_pct", "magnitude_N")
    for c in dm["config"].values:
        part = dm.sel(config=c, **{"controller.kappa": 190.0})
        np.testing.assert_array_equal(part["outcome"].values, ds["outcome"].values[0])
        np.testing.assert_allclose(part["min_hat_height_m"].values, ds["min_hat_height_m"].values[0], atol=1e-9)


def test_restart_on_host_arrays_equals_the_device_restart(smoke):
    """``walker.restart`` of a sweep's host states stays in numpy and gives the arrays (values and dtypes)
    of the jitted, vmapped restart."""
    sw, out, ds = smoke
    st = results.load_steady(out / "steady.npz", ds.attrs["fingerprint"])
    s = jax.tree_util.tree_map(lambda x: np.asarray(x)[[0, 1, 1, 0]], st.state)
    s = s.replace(push_at=np.full_like(s.push_at, 7), tally=s.tally.replace(n_hc_after=np.full_like(s.tally.n_hc_after, 3)))
    host = walker.restart(s)
    dev = jax.device_get(jax.jit(jax.vmap(walker.restart))(s))
    assert isinstance(host.push_at, np.ndarray) and (host.push_at == -1).all() and (host.tally.n_hc_after == 0).all()
    for a, b in zip(jax.tree_util.tree_leaves(host), jax.tree_util.tree_leaves(dev)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_compiling_ahead_changes_nothing_but_the_wait(multi, tmp_path, monkeypatch):
    """``engine.precompile`` (the default): the steady states' program is compiled ahead, then the
    rollout's from a template batch while the steady states run. The template has the real batch's
    shapes (nothing compiled on demand, in either rollout) and the results are the arrays of a run that
    compiles each program when it is first needed."""
    sw, dm = multi
    assert sw.spec.engine.precompile and dm.attrs["precompile"] == 1 and dm.attrs["precompile_misses"] == 0
    assert dm.attrs["steady_precompile_misses"] == 0
    assert dm.attrs["compile_work_s"] > 0
    # the timeline: the steady states' program lowered on the calling thread before they start (that
    # time is prepare_compile_s), the rollout's on the lowering thread; chunks in order, each part's after its start
    tl = json.loads(dm.attrs["timeline"])
    lowers = [e for e in tl["programs"] if e[0] == "lower"]
    assert lowers[0][5] == "steady" and lowers[0][4] == threading.main_thread().name
    assert lowers[0][3] <= tl["steady_start_s"]
    assert dm.attrs["prepare_compile_s"] == pytest.approx(lowers[0][3] - lowers[0][2], abs=2e-3)
    assert {e[4] for e in lowers if e[5] == "rollout"} == {"mjx-walker-lower_0"}
    assert 1 <= sum(e[0] == "compile" for e in tl["programs"]) <= len(lowers)
    for part in ("steady", "rollout"):
        ends = tl[f"{part}_chunk_end_s"]
        assert len(ends) == len(tl[f"{part}_batch"]) > 0 and ends[0] > tl[f"{part}_start_s"]
        assert np.all(np.diff(ends) > 0)
    assert tl["steady_chunk_end_s"][-1] <= tl["rollout_start_s"]
    serial = sweep.load(text_=sw.source, overrides=["engine.precompile=false"])
    before, calls = sys.getswitchinterval(), []  # the run sets SWITCH_INTERVAL_MS, then restores it
    monkeypatch.setattr(sweep.sys, "setswitchinterval", calls.append)
    ds = sweep.run(serial, tmp_path / "serial", progress_bar=False)
    assert calls == [sweep.SWITCH_INTERVAL_MS / 1000.0, before]
    monkeypatch.undo()
    assert ds.attrs["precompile"] == 0 and ds.attrs["compile_s"] > 0
    for v in dm.data_vars:
        np.testing.assert_array_equal(ds[v].values, dm[v].values, err_msg=v)


def test_the_switch_interval_is_set_for_the_sweep_and_restored():
    before = sys.getswitchinterval()
    with sweep._switch_interval(0.2):
        assert sys.getswitchinterval() == pytest.approx(0.0002)
    assert sys.getswitchinterval() == before
    with sweep._switch_interval(0.0):  # 0: left as it is
        assert sys.getswitchinterval() == before
    with pytest.raises(RuntimeError), sweep._switch_interval(1.0):
        raise RuntimeError
    assert sys.getswitchinterval() == before


@pytest.mark.slow
def test_a_parameter_axis_changes_outcomes_per_case_in_one_batch(multi):
    sw, dm = multi
    a = dm.sel(**{"controller.kappa": 190.0})
    b = dm.sel(**{"controller.kappa": 120.0})
    assert not np.array_equal(a["min_hat_height_m"].values, b["min_hat_height_m"].values)
    assert not np.allclose(a["cycle_s"].values, b["cycle_s"].values, rtol=0, atol=1e-6)  # its own steady state
    rows = results.boundaries(dm)
    assert {r["controller.kappa"] for r in rows} == {190.0, 120.0}


@pytest.mark.slow
def test_a_failure_after_the_rollout_loses_no_simulation(smoke, tmp_path, monkeypatch):
    """The finished batch is checkpointed before the results are written: if writing fails (here: a
    disk error), --resume writes them without stepping a single case again."""
    sw, out, ds = smoke
    d = tmp_path / "run"
    real = results.save

    def disk_full(ds_, path):
        raise OSError("No space left on device")

    monkeypatch.setattr(results, "save", disk_full)
    with pytest.raises(OSError):
        sweep.run(sw, d, progress_bar=False)
    assert (d / "checkpoint.npz").is_file()
    monkeypatch.setattr(results, "save", real)
    ds2 = sweep.run(sw, d, resume=True, progress_bar=False)
    assert ds2.attrs["steps_computed"] == 0 and ds2.attrs["resumed_at_chunk"] > 0
    for v in ds.data_vars:
        np.testing.assert_array_equal(ds2[v].values, ds[v].values, err_msg=v)


def test_counts_beyond_32_bits_are_written(smoke, tmp_path):
    """netCDF3 has no 64-bit integers: a sweep of 3.7 G case-steps (61,200 cases x 60,000 steps) must
    still write its results (the count is kept exactly as a float64)."""
    _, _, ds = smoke
    big = ds.copy()
    big.attrs["steps_computed"] = 3_672_000_000
    results.save(big, tmp_path / "r.nc")
    assert results.open_results(tmp_path / "r.nc").attrs["steps_computed"] == 3_672_000_000


ACCEPT = SMOKE.read_text().replace("horizon_s = 2.0", "horizon_s = 4.0")


@pytest.fixture(scope="module")
def full_4s(tmp_path_factory):
    d = tmp_path_factory.mktemp("full4")
    (d / "s.toml").write_text(ACCEPT)
    return sweep.run(sweep.load(d / "s.toml"), d / "run", progress_bar=False)


@pytest.mark.slow
@pytest.mark.parametrize("after", [0.0, 0.2])
def test_early_acceptance_ends_only_cases_that_survive_the_horizon(tmp_path, full_4s, after):
    """``engine.accept_on_orbit``: the reference is the steady gait's state ``after_contact_s`` after its
    right heel contact (the three states one step apart around it); every unpushed case is accepted before
    the horizon, and every case accepted early survived the full horizon without early acceptance."""
    text = ACCEPT + f"\n[engine]\naccept_on_orbit = true\n[acceptance]\nafter_contact_s = {after}\nstrides = 1\nvelocity = 0.3\n"
    p = tmp_path / "acc.toml"
    p.write_text(text)
    sw = sweep.load(p)
    L = round(after / sw.dt)
    assert sweep.orbit_lag_steps(sw) == L
    ds = sweep.run(sw, tmp_path / "run", progress_bar=False)
    st = results.load_steady(tmp_path / "run" / "steady.npz", ds.attrs["fingerprint"])
    lags = [np.asarray(o.step) - 1 - np.asarray(o.last_hc)[:, 0] for o in st.orbit_state]
    assert st.orbit_lag == L and all(np.all(g == L + k) for g, k in zip(lags, (-1, 0, 1) if L else (0, 0, 0)))
    zero = ds.sel(magnitude_N=0.0)
    assert int(zero["accepted_early"].sum()) == zero["accepted_early"].size  # every unpushed case
    assert np.all(zero["decided_s"].values < 4.0)
    acc = ds["accepted_early"].values == 1
    assert np.all(full_4s["survived"].values[acc] == 1) and np.all(ds["survived"].values[acc] == 1)
    np.testing.assert_array_equal(ds["survived"].values, full_4s["survived"].values)
    with pytest.raises(ConfigError, match="acceptance.after_contact_s = 0.2001 s: must be a whole number of steps"):
        sweep.load(p, ["acceptance.after_contact_s=0.2001"])


def test_orbit_distance_is_the_scaled_distance_to_the_orbit_polyline():
    """outcome.orbit_distance: the largest scaled error for three copies of one state; along the polyline
    through three states a step apart (a sub-step time shift) no error at all; phases wrapped."""
    from mjx_walker.model.outcome import orbit_distance

    nq = 9
    scale = np.array([0.01, 0.1, 0.01])
    q0, v0, ph0 = np.linspace(0, 0.8, nq), np.linspace(-1, 1, nq), np.array([0.5, 3.6])
    same = lambda x: np.stack([x] * 3)
    d = lambda q, v, ph, rq, rv, rph: float(orbit_distance(q, v, ph, rq, rv, rph, scale))
    assert d(q0, v0, ph0, same(q0), same(v0), same(ph0)) == 0.0
    v1 = v0.copy(); v1[4] += 0.05
    assert np.isclose(d(q0, v1, ph0, same(q0), same(v0), same(ph0)), 0.5)
    q1 = q0.copy(); q1[0] += 7.0  # x is ignored
    assert d(q1, v0, ph0, same(q0), same(v0), same(ph0)) == 0.0
    # wrapped phases: pi - 0.001 against -pi + 0.001 is 0.002 apart
    assert np.isclose(d(q0, v0, np.array([np.pi - 0.001, 3.6]), same(q0), same(v0),
                        same(np.array([-np.pi + 0.001, 3.6]))), 0.2)
    # three states a step apart: an impact changes velocities by 2.3 rad/s per step
    step = np.zeros(nq); step[5] = 2.3
    rv = np.stack([v0 - step, v0, v0 + step])
    assert np.isclose(d(q0, v0 + 0.4 * step, ph0, same(q0), rv, same(ph0)), 0.0, atol=1e-12)
    assert np.isclose(d(q0, v0 + 0.4 * step, ph0, same(q0), same(v0), same(ph0)), 9.2)  # one state only
    assert np.isclose(d(q0, v0 + 2.0 * step, ph0, same(q0), rv, same(ph0)), 23.0)  # beyond the polyline's end


@pytest.mark.slow
def test_shipped_fig5_agrees_with_the_reference_protocol_on_a_coarse_grid(tmp_path):
    """sweeps/fig5.toml (planar dynamics, 1 ms implicit step, early acceptance, short steady walks)
    against sweeps/fig5_reference.toml (MJX, 0.5 ms explicit, 10 s + 10 s) on a coarse grid with a
    shorter horizon, on the CPU: survival may flip only next to a limit, and few do."""
    from mjx_walker.io import results

    grid = ["modes=['none', 'both']", "timing_pct={start=10, stop=70, step=30}",
            "magnitude_N={start=-160, stop=160, step=40}", "horizon_s=5.0"]
    fast = sweep.run(sweep.load("fig5", grid), tmp_path / "fast", progress_bar=False)
    ref = sweep.run(sweep.load("fig5_reference", grid), tmp_path / "ref", progress_bar=False)
    c = results.compare(ref, fast)
    assert c["cases"] == 2 * 3 * 9
    assert c["flips_elsewhere"] == 0, c
    assert c["survival_flips"] <= 0.1 * c["cases"], c
    sa = ref["outcome"].values == 0
    assert sa.any() and (~sa).any()  # the grid spans both survival and falls in the reference


class _Backend(Exception):
    """Raised by :func:`_raise_backend` with the chunk backend of the walker it was handed."""


def _raise_backend(w, *args, **kwargs):  # stands in for the steady states' first use of their walker
    raise _Backend(w.backend)


@pytest.mark.parametrize("precompile", [True, False])
def test_steady_states_walk_on_the_rollouts_backend(monkeypatch, tmp_path, precompile):
    """With the fused backend, a sweep's steady states walk on it too: a plain chunk program of their
    own (engine.steady.CHUNK_S, no recorder and no snapshots, which made the fused kernel slow to
    compile), made before the grid's rollout is."""
    made = []
    init = engine.Programs.__init__

    def programs(self, w, *args, **kwargs):
        made.append((w.backend, args[:1]))
        init(self, w, *args, **kwargs)

    monkeypatch.setattr(engine.Programs, "__init__", programs)
    monkeypatch.setattr(sweep.steady_mod, "compile_ahead" if precompile else "run", _raise_backend)
    sw = sweep.load(SMOKE, ["sim.dynamics=planar", "sim.backend=pallas", f"engine.precompile={str(precompile).lower()}"])
    with pytest.raises(_Backend, match="^pallas$"):
        sweep.run(sw, tmp_path / "run", progress_bar=False)
    assert [b for b, _ in made] == ["pallas"]  # the rollout's programs, made before the steady states


def test_a_responses_steady_state_walks_on_its_walkers_backend(monkeypatch, tmp_path):
    from mjx_walker.experiments import response

    monkeypatch.setattr(response.steady_mod, "run", _raise_backend)
    with pytest.raises(_Backend, match="^pallas$"):
        response.run("default", tmp_path / "r", overrides={"sim.dynamics": "planar", "sim.backend": "pallas"},
                     progress_bar=False)


# --------------------------------------------------------------------------------------------------
# the writer process (io.writer)
# --------------------------------------------------------------------------------------------------

def _contents_of(ds) -> dict:
    """``results.contents``' shape, from a results Dataset."""
    return {"data": {k: (v.dims, v.values, dict(v.attrs)) for k, v in ds.data_vars.items()},
            "coords": {k: v.values for k, v in ds.coords.items()}, "attrs": dict(ds.attrs)}


def test_the_writer_process_writes_what_this_process_writes(smoke, tmp_path):
    """The same results file, boundaries and figure from the writer process as from this one."""
    from mjx_walker.io import writer

    _, _, ds = smoke
    c = _contents_of(ds)
    (tmp_path / "here").mkdir()
    (tmp_path / "there").mkdir()
    writer.write_files(c, tmp_path / "here", "results.nc", derived=True)
    with writer.Writer() as w:
        took = w.write(c, tmp_path / "there", "results.nc", derived=True)
    assert took["where"] == "process" and took["plot"] > 0
    a, b = (results.open_results(tmp_path / d) for d in ("here", "there"))
    assert a.identical(b)
    assert (tmp_path / "here" / "boundaries.csv").read_text() == (tmp_path / "there" / "boundaries.csv").read_text()
    assert (tmp_path / "there" / "fig5.png").stat().st_size > 10_000


DIES_AT_ONCE = "import sys; sys.stderr.write('no xarray here'); sys.exit(3)"
DIES_WITH_THE_JOB = ("import sys, time; sys.stdout.buffer.write(b'ready %r\\n' % time.time()); sys.stdout.flush(); "
                     "sys.stdin.buffer.read(); sys.stderr.write('no xarray here'); sys.exit(4)")


DIES_WHILE_WRITING = ("import sys, time, pickle, pathlib; sys.stdout.buffer.write(b'ready %r\\n' % time.time()); "
                      "sys.stdout.flush(); job = pickle.load(sys.stdin.buffer); "
                      "pathlib.Path(job['out'], 'results.nc1x2y.tmp').write_bytes(b'half a file'); "
                      "sys.stderr.write('no xarray here'); sys.exit(5)")


@pytest.mark.parametrize("code", [DIES_AT_ONCE, DIES_WITH_THE_JOB, DIES_WHILE_WRITING],
                         ids=["before-ready", "with-the-job", "while-writing"])
def test_a_failed_writer_process_leaves_the_files_to_this_one(smoke, tmp_path, code):
    """A writer that dies before it is ready, once it has the job, or while writing (here: exits, saying
    why): a warning naming its error, the files written here all the same, and no half-written temporary
    file of its left (an older one, and another file's, are left alone)."""
    from mjx_walker.io import writer

    _, _, ds = smoke
    older = tmp_path / "results.nc9z.tmp"  # one of the writer's names, but from before it started
    older.write_bytes(b"not this writer's")
    os.utime(older, (time.time() - 3600, time.time() - 3600))
    (tmp_path / "other.csv3q.tmp").write_bytes(b"another process's, being written")
    w = writer.Writer([sys.executable, "-c", code])
    with pytest.warns(RuntimeWarning, match="writer process failed.*no xarray here"):
        took = w.write(_contents_of(ds), tmp_path, "results.nc", derived=False)
    assert took["where"] == "inline"
    np.testing.assert_array_equal(results.open_results(tmp_path)["outcome"].values, ds["outcome"].values)
    assert not (tmp_path / "fig5.png").exists()  # derived=False: the results file only
    assert sorted(p.name for p in tmp_path.glob("*.tmp")) == ["other.csv3q.tmp", "results.nc9z.tmp"]


@pytest.mark.slow
def test_a_sweep_written_by_the_writer_process_equals_one_written_here(smoke, tmp_path):
    """``engine.writer = "process"`` end to end: the same results as the module's run (written here), and
    the command's summary without reading them back."""
    sw, _, ds = smoke
    sw2 = sweep.load(SMOKE, ["engine.writer=process"])
    attrs = sweep.run(sw2, tmp_path / "run", progress_bar=False, dataset=False)
    assert isinstance(attrs, dict) and json.loads(attrs["write_phases_s"])["where"] == "process"
    ds2 = results.open_results(tmp_path / "run")
    for v in ds.data_vars:
        np.testing.assert_array_equal(ds2[v].values, ds[v].values, err_msg=v)
    assert (tmp_path / "run" / "fig5.png").is_file() and not (tmp_path / "run" / "checkpoint.npz").exists()


def test_the_writer_process_imports_neither_jax_nor_mujoco():
    """What the writer process imports (results, plots, limits) stays free of jax and MuJoCo: that is what
    lets it start in about a second beside the sweep."""
    import subprocess

    code = ("import sys, matplotlib; matplotlib.use('Agg'); import mjx_walker.io.writer as w, mjx_walker.io.plots, "
            "mjx_walker.io.results; w._warm_up(); print(sorted(m for m in ('jax', 'jaxlib', 'mujoco') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


def test_a_writer_handed_to_a_run_is_closed_used_or_not(smoke, tmp_path):
    """The command line starts the writer process at its own start; a run that does not need it (here:
    one finished already, resumed: nothing simulated, nothing written by it) still ends it."""
    from mjx_walker.io import writer

    sw, out, ds = smoke
    w = writer.Writer()
    again = sweep.run(sw, out, resume=True, progress_bar=False, writer=w)
    assert w.proc.poll() is not None  # ended
    np.testing.assert_array_equal(again["outcome"].values, ds["outcome"].values)


def test_a_gpu_is_guessed_from_jax_platforms_and_the_installed_plugins(monkeypatch):
    from mjx_walker.io import writer

    monkeypatch.setattr(writer, "GPU_PLUGINS", ("json",))  # a module every Python has, standing in for a plugin
    monkeypatch.delenv("JAX_PLATFORMS", raising=False)
    assert writer.likely_gpu()
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    assert not writer.likely_gpu()
    monkeypatch.setenv("JAX_PLATFORMS", "cuda,cpu")
    assert writer.likely_gpu()
    monkeypatch.setattr(writer, "GPU_PLUGINS", ("no_such_plugin_here",))
    assert not writer.likely_gpu()
