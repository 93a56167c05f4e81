"""Steady states (:mod:`mjx_walker.steady`): the lean rollout (``engine.lean_steady``) keeps the steady
states the whole walk keeps, and falls back to the whole walk when its tail cannot hold them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_walker import steady, sweep, walker

SMOKE = Path(__file__).resolve().parents[1] / "sweeps" / "smoke.toml"


def _run(sw, lean, **kw):
    w = walker.make_walker(sw.variants[0])
    return steady.run(w, sw.variants, sw.spec.modes, sw.spec.steady, orbit_lag=sweep.orbit_lag_steps(sw),
                      lean=lean, **kw)


@pytest.fixture(scope="module")
def smoke_sw():
    # Early acceptance on: four snapshots (the heel contact and the orbit references around its lag).
    return sweep.load(SMOKE, overrides=["engine.accept_on_orbit=true", "sim.dynamics=planar"])


@pytest.fixture(scope="module")
def whole(smoke_sw):
    return _run(smoke_sw, lean=False)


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


def test_lean_steady_states_are_the_whole_walks(smoke_sw, whole):
    """Sampling heel contacts every 0.1 s and keeping snapshots only in the last chunks changes no
    steady state, stride or reference state (the walk is split: its tail is shorter than it)."""
    lean = _run(smoke_sw, lean=True)
    total = steady._steps(smoke_sw.spec.steady, smoke_sw.dt)[1]
    assert lean.info["tail_steps"] < total and whole.info["tail_steps"] == total
    assert "lean_fallback" not in lean.info
    settle = steady._steps(smoke_sw.spec.steady, smoke_sw.dt)[0]
    assert whole.walking.all() and all((o.step > settle).all() for o in whole.orbit_state)  # references taken
    _same(lean, whole)
    assert lean.info["steps_computed"] == whole.info["steps_computed"]  # the same walk, in two parts


def test_lean_steady_states_fall_back_to_the_whole_walk(smoke_sw, whole, monkeypatch):
    """A tail too short for a stride (here forced: 0.1 s, so the bulk, in whole chunks, runs to the end
    and the tail takes no snapshot) cannot hold the snapshots: the steady states are run again whole,
    and are the whole walk's (the programs are the other test's: nothing new to compile)."""
    setup = steady._setup

    def short_tail(*a, **k):
        kw = setup(*a, **k)
        if a[3] if len(a) > 3 else k.get("lean"):
            kw.update(tail=kw["recorder"].every)
        return kw

    monkeypatch.setattr(steady, "_setup", short_tail)
    lean = _run(smoke_sw, lean=True)
    assert lean.info.get("lean_fallback") == 1
    _same(lean, whole)


def test_lean_programs_compiled_ahead_are_the_ones_used(smoke_sw, whole):
    """The sweep's path: the bulk's program lowered ahead, the tail's lowered later (``lower_tail``);
    the steady states compile nothing on demand and are the whole walk's."""
    w = walker.make_walker(smoke_sw.variants[0])
    spec, lag = smoke_sw.spec.steady, sweep.orbit_lag_steps(smoke_sw)
    batch = steady.start(w, smoke_sw.variants, smoke_sw.spec.modes, spec)
    with steady.compile_ahead(w, smoke_sw.variants, batch, spec, lag, lean=True) as progs:
        assert progs.bulk is not None and progs._tail_args is not None  # the tail waits for lower_tail
        progs.lower_tail()
        st = steady.run(w, smoke_sw.variants, smoke_sw.spec.modes, spec, orbit_lag=lag, batch=batch,
                        programs=progs, lean=True)
    assert st.info["precompile_misses"] == 0 and progs.tail.misses == 0 and progs.bulk.misses == 0
    _same(st, whole)
    with pytest.raises(ValueError, match="lean"):  # programs made for the other setting
        steady.run(w, smoke_sw.variants, smoke_sw.spec.modes, spec, orbit_lag=lag, batch=batch,
                   programs=steady.compile_ahead(w, smoke_sw.variants, batch, spec, lag), lean=True)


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
