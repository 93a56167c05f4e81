"""Steady states (:mod:`mjx_walker.engine.steady`): the program compiled ahead is the one the steady
states use, the states kept and the strides timed from chunk ends are those a recorded walk with
per-step snapshots gives, and a steady state that did not converge says why."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_walker import engine
from mjx_walker.analysis import gait
from mjx_walker.engine import steady
from mjx_walker.experiments import sweep
from mjx_walker.model import walker

SMOKE = Path(__file__).resolve().parents[1] / "sweeps" / "smoke.toml"


def _run(sw, **kw):
    w = walker.make_walker(sw.variants[0])
    return steady.run(w, sw.variants, sw.spec.modes, sw.spec.steady, orbit_lag=sweep.orbit_lag_steps(sw), **kw)


@pytest.fixture(scope="module")
def smoke_sw():
    # Early acceptance on: four snapshots (the heel contact and the orbit references around its lag).
    return sweep.load(SMOKE, overrides=["engine.accept_on_orbit=true", "sim.dynamics=planar"])


@pytest.fixture(scope="module")
def whole(smoke_sw):
    return _run(smoke_sw)


def _same(a: steady.Steady, b: steady.Steady):
    for x, y in zip(jax.tree_util.tree_leaves((a.state, a.orbit_state)), jax.tree_util.tree_leaves((b.state, b.orbit_state))):
        if np.issubdtype(np.asarray(x).dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)
        else:
            np.testing.assert_array_equal(x, y)
    for k in ("hc_step", "outcome", "converged", "walking"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    for k in ("cycle_s", "change_pct", "strides_s"):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=1e-12, err_msg=k)


def test_programs_compiled_ahead_are_the_ones_used(smoke_sw, whole):
    """The sweep's path: the steady states' program lowered ahead; the steady states compile nothing on
    demand and are the ones computed without compiling ahead."""
    w = walker.make_walker(smoke_sw.variants[0])
    spec, lag = smoke_sw.spec.steady, sweep.orbit_lag_steps(smoke_sw)
    batch = steady.start(w, smoke_sw.variants, smoke_sw.spec.modes, spec)
    with steady.compile_ahead(w, batch, spec, lag) as progs:
        st = steady.run(w, smoke_sw.variants, smoke_sw.spec.modes, spec, orbit_lag=lag, batch=batch,
                        programs=progs)
    assert st.info["precompile_misses"] == 0 and progs.misses == 0
    settle = steady._steps(spec, smoke_sw.dt)[0]
    assert whole.walking.all() and all((o.step > settle).all() for o in whole.orbit_state)  # references taken
    _same(st, whole)


def test_a_steady_state_not_converged_says_why(smoke_sw, whole):
    """The smoke sweep's real steady states converge (no reason given); copies made to fail each way
    name the cause: a fall, too few strides after the switch (the walk too short), strides still changing."""
    spec = smoke_sw.spec.steady
    assert whole.converged.all() and steady.why_not_converged(whole, spec) == [None] * len(whole.converged)
    n = len(whole.converged)
    assert n == 2
    no = np.zeros(n, bool)
    why = steady.why_not_converged(dataclasses.replace(whole, converged=no, walking=np.array([False, True]),
                                                       change_pct=np.array([np.nan, np.nan])), spec)
    assert why[0] == "it did not keep walking" and "lengthen steady.after_switch_s" in why[1]
    why = steady.why_not_converged(dataclasses.replace(whole, converged=np.array([True, False]),
                                                       change_pct=np.array([0.1, 2.5])), spec)
    assert why[0] is None and f"differ by 2.50 % > {spec.tolerance_pct:g} %" in why[1]
    why = steady.why_not_converged(dataclasses.replace(whole, converged=no, untimed=np.array([False, True]),
                                                       change_pct=np.array([np.nan, np.nan])), spec)
    assert "lengthen steady.after_switch_s" in why[0] and "could not be timed" in why[1]


def _hc_sample(w, p, s):
    return dict(n_hc=s.n_hc[0], last_hc=s.last_hc[0])


def test_kept_states_and_strides_equal_a_recorded_walk_with_snapshots(smoke_sw, whole):
    """The oracle: the same batch walked once with a recorder every step (every right heel contact's
    step) and the four snapshots taken inside the step loop (engine.chunk.case_step), as the steady
    states were once computed. The chunk-end states time the same strides, and the states walked again
    to their steps are those snapshots."""
    w = walker.make_walker(smoke_sw.variants[0])
    spec, lag = smoke_sw.spec.steady, sweep.orbit_lag_steps(smoke_sw)
    p, s = steady.start(w, smoke_sw.variants, smoke_sw.spec.modes, spec)
    settle, total = steady._steps(spec, w.dt)
    chunk = engine.chunking(total, 3 * steady._chunk(w.dt))[0]
    ref = engine.rollout(w, p, s, total, chunk_steps=chunk, recorder=engine.Recorder(1, _hc_sample),
                         snapshot=steady.lags(lag))
    assert lag > 0 and steady._chunk(w.dt) < chunk  # the references' own lags; other chunks than the oracle's
    for got, want in zip((whole.state, *whole.orbit_state), ref.snapshot):
        for x, y in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)
        assert (np.asarray(got.step) > settle).all()  # taken after the switch
    for i in range(len(whole.converged)):
        hc = gait.event_steps(ref.records["n_hc"][i], ref.records["last_hc"][i])
        T = np.diff(hc[hc >= settle]) * w.dt
        assert T.size >= spec.strides
        np.testing.assert_array_equal(whole.strides_s[i, :T.size], T)
        assert np.isnan(whole.strides_s[i, T.size:]).all()
    assert not whole.untimed.any()


def test_heel_contacts_from_chunk_ends_are_complete_or_flagged():
    """Each kept state holds its latest TALLY_RECENT right heel contacts: every contact is recovered when no
    chunk holds more, and a walk whose chunk held more is flagged, never given a wrong stride."""
    from mjx_walker.model.state import NO_STEP, TALLY_RECENT

    def recent(hcs):  # one kept state's tally.hc_recent (one case)
        r = np.full((1, TALLY_RECENT), NO_STEP, np.int32)
        r[0, TALLY_RECENT - len(hcs):] = hcs
        return r

    hcs, timed = steady.heel_contacts([recent([]), recent([100, 1100]), recent([100, 1100, 2100, 3100])],
                                      np.array([4]))
    assert timed.tolist() == [True] and hcs[0].tolist() == [100, 1100, 2100, 3100]
    many = list(range(10, 10 + 10 * (TALLY_RECENT + 1), 10))  # TALLY_RECENT + 1 contacts in one chunk
    hcs, timed = steady.heel_contacts([recent([]), recent(many[-TALLY_RECENT:])], np.array([len(many)]))
    assert timed.tolist() == [False]
    strides, cycle, change = steady._strides(hcs, timed, 0, 0.001, 2)
    assert np.isnan(strides).all() and np.isnan(cycle).all() and np.isnan(change).all()


def test_kept_state_targets_follow_the_step_loops_snapshot_rule():
    """The step each kept state is walked to is the one the step loop's snapshots kept (engine.chunk.case_step:
    after each step, the state is kept for lag k where step - 1 - last_hc == k; last_hc starts at -1, the
    snapshot at the first state), for random heel-contact sequences, strides shorter than the lag and walks
    that end early included."""
    rng = np.random.default_rng(3)
    for _ in range(400):
        final = int(rng.integers(0, 120))
        hc = np.unique(rng.integers(0, max(final, 1), size=int(rng.integers(0, 8))))
        hc = hc[hc < final]
        for lag in (0, 1, 3, 7):
            kept, last = 0, -1  # the step of the state kept (the first state: 0)
            for step in range(final):  # the step from `step` to `step + 1`
                if step in hc:
                    last = step
                if step + 1 - 1 - last == lag:
                    kept = step + 1
            got = steady._targets([hc.astype(np.int64)], np.array([final]), lag)[0]
            assert (0 if got < 0 else got) == kept, (hc.tolist(), final, lag)
