"""Beyond the paper, and the analyses on top of sweeps: delays, activation dynamics, the friction limit,
Fig. 6 responses, the findings table, and the MuJoCo C baseline."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_walker.experiments import baseline
from mjx_walker.config import walker_config as config
from mjx_walker.model import contact
from mjx_walker.model import delays
from mjx_walker import engine
from mjx_walker.io import findings
from mjx_walker.experiments import response
from mjx_walker.engine import steady
from mjx_walker.model import walker
from mjx_walker.model.state import Outcome

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "configs" / "default.toml"


# --------------------------------------------------------------------------------------------------
# delays and activation dynamics
# --------------------------------------------------------------------------------------------------

def test_a_delay_of_n_steps_shifts_the_signal_by_exactly_n_steps():
    buf = jnp.full((6, 2), -1.0)  # a history of 5 steps (+ the current one), initial value -1
    for d in (0, 1, 3, 5):
        b = buf
        out = []
        for n in range(20):
            b, y = delays.delayed(b, jnp.asarray(n), jnp.full(2, float(n)), jnp.asarray(d))
            out.append(float(y[0]))
        expect = [float(n - d) if n >= d else -1.0 for n in range(20)]
        assert out == expect, (d, out)
    empty = jnp.zeros((0, 2))
    b, y = delays.delayed(empty, jnp.asarray(3), jnp.ones(2), jnp.asarray(0))
    assert b.shape == (0, 2) and float(y[0]) == 1.0  # no history compiled: the signal itself


def _run(cfg, plist, steps=600):
    w = walker.make_walker(cfg)
    p = engine.batch(plist)
    return engine.rollout(w, p, engine.init_batch(w, p), steps, chunk_steps=200, stop_when_done=False).state


@pytest.fixture(scope="module")
def delay_runs():
    """The default walker without a history, and with a 20 ms history and per-case delays 0 / 10 / 20 ms
    of each kind, plus activation dynamics, all in one batch (0.3 s)."""
    cfg0 = config.load_config(DEFAULT)
    cfg = config.load_config(DEFAULT, {"delays.buffer_ms": 20.0})
    base0 = walker.params_from_config(cfg0, xp=np)
    base = walker.params_from_config(cfg, xp=np)
    n = lambda ms: np.int32(round(ms / 1000 / cfg.sim.dt_s))
    both = walker.with_reset(base, "both", 0)
    both = both.replace(reset_mode=np.asarray(both.reset_mode), reset_start=np.asarray(both.reset_start))
    per_muscle = lambda ms: np.full(9, n(ms), np.int32)
    loops = walker.params_from_config(config.load_config(DEFAULT, {"delays.buffer_ms": 20.0, "delays.hip_loop_ms": 5.0,
                                                                   "delays.knee_loop_ms": 10.0,
                                                                   "delays.ankle_loop_ms": 20.0}), xp=np)
    cases = [base,
             base.replace(delay_prop=per_muscle(10)), base.replace(delay_prop=per_muscle(20)),
             both.replace(delay_contact=n(20)), base.replace(delay_motor=n(10)),
             base.replace(act_dynamics=np.asarray(1.0, base.act_dynamics.dtype)),
             both, base.replace(delay_contact=n(20)),
             loops,  # 8: the hip / knee / ankle loops at 5 / 10 / 20 ms
             base.replace(delay_prop=np.where(np.arange(9) == 4, n(20), 0).astype(np.int32))]  # 9: TA's alone
    return _run(cfg0, [base0]), _run(cfg, cases)


@pytest.mark.slow
def test_zero_delays_leave_the_step_unchanged(delay_runs):
    """To rounding, not bit for bit: the history buffer changes how XLA fuses the step, and with it where
    multiply-adds are contracted (about 1e-14 in qvel after 0.3 s); a delay of one step moves it by 1e-6."""
    none, with_buffer = delay_runs
    for a, b in ((none.qpos[0], with_buffer.qpos[0]), (none.qvel[0], with_buffer.qvel[0]),
                 (none.phi[0], with_buffer.phi[0]), (none.act[0], with_buffer.act[0])):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-11)


@pytest.mark.slow
def test_per_case_delays_change_behaviour_inside_one_batch(delay_runs):
    _, s = delay_runs
    q = s.qpos
    for i in (1, 2, 4, 5):
        assert np.abs(q[i] - q[0]).max() > 1e-6, f"case {i} behaves as the undelayed case"
    assert np.abs(q[1] - q[2]).max() > 1e-6  # 10 ms and 20 ms differ too
    assert np.abs(q[3] - q[6]).max() > 1e-6  # a late contact signal changes the resets
    # The contact delay only acts through the resets: without reset the walk is unchanged by it.
    np.testing.assert_array_equal(q[7], q[0])
    # per-loop delays act, and differ from a uniform 10 or 20 ms; one muscle's delay alone acts too
    for i in (8, 9):
        assert np.abs(q[i] - q[0]).max() > 1e-6, f"case {i} behaves as the undelayed case"
    assert min(np.abs(q[8] - q[1]).max(), np.abs(q[8] - q[2]).max()) > 1e-6


def test_a_delay_per_column_reads_each_column_at_its_own_slot():
    """``delays.read`` with a vector: column j is the value of step n - delay[j]; equal delays give
    exactly the one-slot read (a uniform delay through the per-muscle path is the same signal)."""
    hist = 6
    buf = jnp.zeros((hist + 1, 2, 3))
    for n in range(10):
        buf = delays.write(buf, jnp.asarray(n), jnp.broadcast_to(jnp.asarray([100.0, 200.0, 300.0]) + n, (2, 3)))
    step = jnp.asarray(9)
    got = np.asarray(delays.read(buf, step, jnp.asarray([0, 2, 5])))
    np.testing.assert_array_equal(got, np.broadcast_to([109.0, 207.0, 304.0], (2, 3)))
    for d in (0, 3, 6):
        np.testing.assert_array_equal(np.asarray(delays.read(buf, step, jnp.full(3, d))),
                                      np.asarray(delays.read(buf, step, jnp.asarray(d))))


def test_loop_delays_map_to_the_muscles_of_each_loop():
    cfg = config.load_config(DEFAULT, {"delays.buffer_ms": 30.0, "delays.proprioceptive_ms": 3.0,
                                       "delays.hip_loop_ms": 5.0, "delays.knee_loop_ms": 10.0,
                                       "delays.ankle_loop_ms": 20.0})
    steps = walker.params_from_config(cfg, xp=np).delay_prop * cfg.sim.dt_s * 1000.0  # in ms
    got = dict(zip(config.MUSCLES, np.round(steps, 9).tolist()))
    assert got == {"IL": 8, "GM": 8, "RF": 8, "BFL": 8, "VA": 13, "BFS": 13, "TA": 23, "SO": 23, "GC": 23}
    # the sum of the common and the loop delay must fit the history, and the error names the loop's key
    with pytest.raises(config.ConfigError, match=r"delays.ankle_loop_ms = 20.0 ms: with delays.proprioceptive_ms = 15.0"):
        config.load_config(DEFAULT, {"delays.buffer_ms": 30.0, "delays.proprioceptive_ms": 15.0,
                                     "delays.ankle_loop_ms": 20.0})
    with pytest.raises(config.ConfigError, match="delays.knee_loop_ms"):
        config.load_config(DEFAULT, {"delays.buffer_ms": 30.0, "delays.knee_loop_ms": 0.7})


def test_delays_must_fit_the_compiled_history():
    with pytest.raises(config.ConfigError, match="must be <= delays.buffer_ms"):
        config.load_config(DEFAULT, {"delays.motor_ms": 10.0})
    with pytest.raises(config.ConfigError, match="whole number of steps"):
        config.load_config(DEFAULT, {"delays.buffer_ms": 10.2})


# --------------------------------------------------------------------------------------------------
# friction limit
# --------------------------------------------------------------------------------------------------

def test_coulomb_limit_caps_the_horizontal_force_and_slides_the_anchor():
    rng = np.random.default_rng(0)
    n = 200
    x, z = rng.normal(0, 0.02, n), -np.abs(rng.normal(0, 0.004, n))
    vx, vz = rng.normal(0, 0.5, n), rng.normal(0, 0.1, n)
    anchor, prev = x + rng.normal(0, 0.02, n), np.ones(n, bool)
    k = dict(kx=5000.0, cx=100.0, kz=25000.0, cz=500.0)
    fx0, fz0, a0, t0 = contact.point_forces(x, z, vx, vz, anchor, prev, **k)
    fx, fz, a, t = contact.point_forces(x, z, vx, vz, anchor, prev, mu=0.6, **k)
    np.testing.assert_array_equal(fz, fz0)
    assert np.all(np.abs(fx) <= 0.6 * fz + 1e-12)
    capped = np.abs(fx0) > 0.6 * fz0
    assert capped.sum() > 20 and (~capped).sum() > 20  # the sample has both
    np.testing.assert_array_equal(fx[~capped], fx0[~capped])
    np.testing.assert_array_equal(a[~capped], a0[~capped])
    # sliding: the moved anchor gives exactly the capped force with the same spring-damper
    np.testing.assert_allclose(-5000.0 * (x[capped] - a[capped]) - 100.0 * vx[capped], fx[capped], atol=1e-9)
    # mu = 0 is "no limit" (the default), identical to the unlimited ground, in numpy and in JAX
    fxj, *_ = contact.point_forces(*(jnp.asarray(v) for v in (x, z, vx, vz, anchor, prev)), mu=jnp.asarray(0.0), **k)
    np.testing.assert_allclose(np.asarray(fxj), fx0, atol=1e-12)
    assert config.load_config(DEFAULT).ground.mu == 0.0


# --------------------------------------------------------------------------------------------------
# Fig. 6 responses
# --------------------------------------------------------------------------------------------------

def test_response_contact_bars_match_the_recorded_trajectory(tmp_path):
    spec = steady.SteadySpec(settle_s=2.0, after_switch_s=3.0, strides=2, tolerance_pct=5.0)
    doc = response.run(None, tmp_path, reset="both", magnitude=40.0, timing=30.0, seconds=3.0, progress_bar=False,
                       steady_spec=spec)
    for f in ("fig6.png", "response.json", "response.npz"):
        assert (tmp_path / f).stat().st_size > 0, f
    z = np.load(tmp_path / "response.npz")
    case = doc["cases"][0]
    assert json.loads((tmp_path / "response.json").read_text())["cases"][0]["magnitude_N"] == 40.0
    t = z["t"]
    dt_rec = float(t[1] - t[0])
    for i, times in ((1, case["contact_times_s"]), (0, case["unpushed_contact_times_s"])):
        c = z["in_contact"][i][:, 0]
        rising = t[1:][c[1:] & ~c[:-1]]
        for tc in times:
            if tc <= t[0]:
                continue  # the steady heel contact itself, before the first sample
            assert np.min(np.abs(rising - tc)) <= dt_rec + 1e-9, (i, tc)
    shifts = case["contact_shift_s"]
    after_p = [x for x in case["contact_times_s"] if x > case["onset_s"]]
    after_u = [x for x in case["unpushed_contact_times_s"] if x > case["onset_s"]]
    assert shifts == pytest.approx([a - b for a, b in zip(after_p, after_u)])
    assert case["hat_speed_m_s"]["max"] > case["hat_speed_m_s"]["unpushed_mean"]  # pushed forward: faster
    response.redraw(tmp_path)  # from the files alone


# --------------------------------------------------------------------------------------------------
# findings and the MuJoCo C baseline
# --------------------------------------------------------------------------------------------------

def _limits_ds(limits):
    """A results-like Dataset whose boundaries are ``limits[mode] = (lower, upper)`` at 3 timings."""
    import xarray as xr

    mags = np.arange(-100.0, 101.0, 10.0)
    modes = list(limits)
    oc = np.ones((1, len(modes), 3, mags.size), np.int8)
    for j, m in enumerate(modes):
        lo, up = limits[m]
        oc[0, j, :, (mags >= lo) & (mags <= up)] = Outcome.WALKING
    dims = ("config", "mode", "timing_pct", "magnitude_N")
    return xr.Dataset({"outcome": (dims, oc), "baseline_ok": (dims, np.ones_like(oc))},
                      coords={"config": ["w"], "mode": modes, "timing_pct": [0.0, 30.0, 60.0], "magnitude_N": mags})


def test_findings_follow_their_definitions():
    row, = findings.table(_limits_ds({"none": (-40, 50), "contact": (-80, 50), "off": (-40, 70), "both": (-60, 90)}))
    assert row["a"]["holds"] and row["a"]["mean_N"] == 40.0 and row["a"]["timings_wider"] == 3
    assert row["b"]["holds"] and row["b"]["mean_N"] == 20.0
    assert row["c_holds"] and (row["c_backward"]["mean_N"], row["c_forward"]["mean_N"]) == (20.0, 40.0)
    row, = findings.table(_limits_ds({"none": (-40, 50), "contact": (-30, 50), "off": (-40, 50), "both": (-60, 40)}))
    assert not row["a"]["holds"] and row["a"]["timings_narrower"] == 3
    assert not row["b"]["holds"] and not row["c_holds"]  # (b): no gain; (c): forward side narrower
    assert "walkers where it holds (of 1 judged)" in findings.markdown([row])


def test_findings_from_boundaries_csv_equal_those_from_the_results(tmp_path):
    """A run directory without its results.nc (a large file left where the map ran) gets the same findings
    from its boundaries.csv, written by the sweep's own writer."""
    from mjx_walker.io import results
    ds = _limits_ds({"none": (-40, 50), "contact": (-80, 30), "off": (-50, 70), "both": (-60, 90)})
    results.write_boundaries(ds, tmp_path / "boundaries.csv")
    rows = findings.write(tmp_path)
    assert rows == findings.table(ds)
    assert rows[0]["config"] == "w" and rows[0]["a"]["mean_N"] == 40.0 and rows[0]["b"]["holds"]
    assert (tmp_path / "findings.md").read_text().strip() == findings.markdown(findings.table(ds))
    # a push axis is a column after mode: its values are walkers of their own, not merged
    text = (tmp_path / "boundaries.csv").read_text().splitlines()
    head, body = text[0].split(","), [line.split(",") for line in text[1:]]
    at = head.index("timing_pct")
    wide = [head[:at] + ["duration_s"] + head[at:]] + [r[:at] + [d] + r[at:] for d in ("0.1", "0.2") for r in body]
    (tmp_path / "wide.csv").write_text("\n".join(",".join(r) for r in wide) + "\n")
    two = findings.table_of_limits(*findings.read_boundaries(tmp_path / "wide.csv"))
    assert [(r["config"], r["duration_s"]) for r in two] == [("w", "0.1"), ("w", "0.2")]
    assert all(r["a"] == rows[0]["a"] for r in two)


def _pushed_case(overrides=None):
    """(cfg, walker, p, s) of the default walker from its start, both resets from 0.5 s, -60 N at 0.75 s
    for 0.1 s (numpy, one case): what the MuJoCo C baselines are checked on."""
    cfg = config.load_config(DEFAULT, overrides)
    w = walker.make_walker(cfg)
    p = walker.params_from_config(cfg, reset="both", reset_start_s=0.5, xp=np)
    p = p.replace(push_force=np.asarray(-60.0), push_start=np.int32(1500), push_steps=np.int32(200))
    return cfg, w, p, jax.device_get(walker.init_state(w, jax.tree_util.tree_map(np.asarray, p)))


def test_mujoco_c_baseline_steps_the_same_model_as_mjx():
    """The baseline (MuJoCo C + the same equations in numpy) follows the MJX step to round-off over
    2 s, pushes and phase resets included."""
    cfg, w, p, s = _pushed_case()
    c = baseline.run(baseline.from_state(cfg, p, s), 4000)
    from mjx_walker.model.step import step

    ref = jax.jit(lambda s: jax.lax.fori_loop(0, 4000, lambda i, s: step(w, p, s), s))(s)
    np.testing.assert_allclose(c.d.qpos, np.asarray(ref.qpos), atol=1e-9)
    np.testing.assert_allclose(c.phi, np.asarray(ref.phi), atol=1e-9)
    assert c.n_hc == int(ref.n_hc[0]) >= 2 and c.outcome == int(ref.outcome) == Outcome.WALKING


@pytest.mark.parametrize("ground", [
    pytest.param({}, id="paper"),
    pytest.param({"ground.mu_static": 0.9, "ground.mu_sliding": 0.6}, id="stick-slip", marks=pytest.mark.slow),
    pytest.param({"ground.mu": 0.7}, id="cap", marks=pytest.mark.slow)])
def test_compiled_mujoco_c_baseline_equals_the_numpy_baseline(ground):
    """The compiled baseline (MuJoCo C called from numba, its own loops of the equations) follows the
    numpy baseline to round-off over 2 s: pushes, phase resets, friction models, outcome, heel contacts."""
    pytest.importorskip("numba")
    from mjx_walker.experiments import baseline_numba

    cfg, _, p, s = _pushed_case(ground)
    ref = baseline.run(baseline.from_state(cfg, p, s), 4000)
    c = baseline_numba.Case(cfg, p, s)
    assert c.run(4000) == ref.step == 4000 or ref.outcome != Outcome.WALKING
    np.testing.assert_allclose(c.d.qpos, ref.d.qpos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c.d.qvel, ref.d.qvel, rtol=0, atol=1e-8)
    np.testing.assert_allclose(c.phi, ref.phi, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c.anchor, ref.anchor, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(c.sliding, ref.sliding)
    assert (c.step, c.outcome, c.outcome_step, int(c.ist[8])) == (ref.step, ref.outcome, ref.outcome_step, ref.n_hc)
    assert ref.n_hc >= 2


def test_delay_margin_of_a_pd_loop_on_an_inertia_is_the_closed_form():
    """benchmarks/delay_margin.py on J s^2 + (K + D s) e^{-s tau} = 0 (no lag, no undelayed damping): the
    crossover solves J w^2 = |K + j w D| and the margin is atan(w D / K) / w; a lag only lowers it."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "delay_margin.py"
    spec = importlib.util.spec_from_file_location("delay_margin", path)
    dm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dm)
    K, D, J = 2000.0, 40.0, 0.3
    # J^2 w^4 - D^2 w^2 - K^2 = 0
    w2 = (D ** 2 + np.sqrt(D ** 4 + 4 * J ** 2 * K ** 2)) / (2 * J ** 2)
    wc = np.sqrt(w2)
    got_wc, got_tau = dm.delay_margin(K, D, J, 1e-12, 0.0)
    assert got_wc == pytest.approx(wc, rel=1e-3)
    assert got_tau == pytest.approx(np.arctan(wc * D / K) / wc, rel=1e-3)
    assert dm.delay_margin(K, D, J, 1e-12, 0.005)[1] < got_tau
    assert dm.delay_margin(K, 0.0, J, 1e-12, 0.0)[1] == pytest.approx(0.0, abs=1e-6)  # no damping: no margin
