"""The gait metrics of many records at once (``analysis.gait_metrics_batch``, what a calibration's population
is measured with) and the incremental config of a candidate (``schema.rebuild``): each equal to the simple
computation it replaces, case by case."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from mjx_walker.analysis import gait
from mjx_walker.config import schema
from mjx_walker.config import walker_config as config
from mjx_walker.config.walker_config import ConfigError
from mjx_walker.experiments import calibrate

ROOT = Path(__file__).resolve().parents[1]


def _record(w, cfg, samples=1700, every=5, stride=1000, stance=600, start=40, fx=0.15, stop=None, chatter=(),
            period=None):
    """A synthetic record of a walker whose right foot lands every ``stride`` steps from ``start`` (the left
    half a stride later) and stays ``stance`` steps, with sinusoidal GRFs and joint angles; it freezes at
    step ``stop`` (as an ended case does) and its right foot touches down again ``d`` steps after each
    lift-off for every ``d`` in ``chatter`` (spurious touchdowns, and a touchdown and a lift-off inside one
    sample interval for d < every). The oscillator's phase turns once every ``period`` steps (the stride)."""
    bw = cfg.body.mass_kg * cfg.body.gravity_m_s2
    steps = np.arange(1, samples + 1) * every
    live = steps if stop is None else np.minimum(steps, stop)
    ns = steps.size
    rec = {"step": live.astype(np.int32), "outcome": np.zeros(ns, np.int32),
           "qpos": np.zeros((ns, w.mj_model.nq), np.float32), "grf": np.zeros((ns, 2, 2), np.float32)}
    ph = 2 * np.pi * ((live - start) / (period or stride) % 1.0)
    rec["phi"] = np.stack([ph, (ph + np.pi) % (2 * np.pi)], 1).astype(np.float32)
    rec["qpos"][:, w.index.root_qpos[0]] = 1.3 * live * w.dt
    for k, i in enumerate(w.index.leg_qpos):
        rec["qpos"][:, i] = 0.3 * np.sin(ph + k)
    for k in ("n_touchdown", "last_touchdown", "n_liftoff", "last_liftoff"):
        rec[k] = np.zeros((ns, 2), np.int32)
    for leg, first in ((0, start), (1, start + stride // 2)):
        hc = np.arange(first, live[-1], stride)
        lo = hc + stance
        td = np.sort(np.concatenate([hc] + [lo + d for d in chatter])) if leg == 0 else hc
        lo = np.sort(np.concatenate([lo] + [lo + d + 2 for d in chatter])) if leg == 0 else lo
        for key, ev in (("touchdown", td), ("liftoff", lo)):
            n = np.searchsorted(ev, live, side="right")
            rec["n_" + key][:, leg] = n
            rec["last_" + key][:, leg] = np.where(n > 0, ev[np.maximum(n - 1, 0)], -1) if ev.size else -1
        if leg == 0:
            for a, b in zip(hc, hc + stance):
                on = (live >= a) & (live < b)
                s = (live[on] - a) / (b - a)
                rec["grf"][on, 0, 0] = -fx * np.sin(2 * np.pi * s) * bw
                rec["grf"][on, 0, 1] = np.sin(np.pi * s) * bw
    if stop is not None:
        rec["outcome"][live >= stop] = 1
    return rec


def _cases(w, cfg):
    """Records unlike each other: strides, stances, a fall, chatter, one without a second heel contact."""
    return [
        (_record(w, cfg), 0),
        (_record(w, cfg, stride=1040, stance=640, fx=0.25), 2000),
        (_record(w, cfg, stop=5200), 0),  # falls after five strides: frozen from there on
        (_record(w, cfg, chatter=(30, 3)), 1500),  # spurious touchdowns, some inside one sample interval
        (_record(w, cfg, stride=9000, period=1000), 0),  # one heel contact: cycles from the oscillator's phase
        (_record(w, cfg, start=8000), 8200),  # nothing after start_step: no cycle
    ]


def _same(a, b, path=""):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=path)
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), path
    else:
        assert a == b, path


def test_a_batch_gives_each_case_its_own_metrics(w, cfg):
    """The metrics of a batch of unlike records are each record's own (``gait_metrics`` of it alone): no
    case's cycles, padding or events leak into another's."""
    cases = _cases(w, cfg)
    recs = {k: np.stack([r[k] for r, _ in cases]) for k in cases[0][0]}
    many = gait.gait_metrics_batch([cfg] * len(cases), w, recs, ["none"] * len(cases), [s for _, s in cases])
    for (r, s), m in zip(cases, many):
        _same(gait.gait_metrics(cfg, w, r, "none", start_step=s), m)
    assert cfg.walk.steady_cycles >= 8
    assert [m["n_cycles"] for m in many] == [8, 6, 5, 6, 8, 0]
    assert [m["cycle_source"] for m in many][:4] == ["heel contact"] * 4 and many[4]["cycle_source"] == "oscillator phase"
    assert many[0]["cycle_s"] == pytest.approx(1000 * w.dt) and many[1]["cycle_s"] == pytest.approx(1040 * w.dt)
    assert many[0]["duty_factor"] == pytest.approx(0.6) and many[1]["duty_factor"] == pytest.approx(640 / 1040)
    assert many[3]["touchdowns_per_stride"] == pytest.approx(3.0)  # the heel contact and two spurious ones
    assert many[2]["fell"] and math.isnan(many[5]["cycle_s"])
    with pytest.raises(ValueError, match="one of each per case"):
        gait.gait_metrics_batch([cfg], w, recs, ["none"], [0])
    assert gait.gait_metrics_batch([], w, {k: v[:0] for k, v in recs.items()}, [], []) == []


def test_cases_ended_before_their_record_are_measured_on_one_sample(w, cfg):
    """A case that ended before its record began (frozen: its first sample repeated) is measured on its first
    sample alone; the batch's metrics equal those of every sample measured (``_gait_metrics_cases``), for the
    ended cases (one with touchdowns before it froze) and the walking ones beside them."""
    cases = _cases(w, cfg)
    late = {k: v[1100:] for k, v in _record(w, cfg, samples=2800, stop=5200).items()}  # from step 5505 on: frozen at 5200, after five strides
    assert (late["outcome"] == 1).all() and (late["step"] == 5200).all() and late["n_touchdown"][0, 0] > 0
    never = {k: v[1100:] for k, v in _record(w, cfg, samples=2800, stop=3).items()}  # fell before its first event
    ended = [(late, 0), (never, 0), (late, 5300)]
    mix = [cases[0], ended[0], cases[2], ended[1], cases[3], ended[2]]
    recs = {k: np.stack([r[k] for r, _ in mix]) for k in mix[0][0]}
    args = ([cfg] * len(mix), w, recs, ["none"] * len(mix), [s for _, s in mix])
    many = gait.gait_metrics_batch(*args)
    full = gait._gait_metrics_cases(*args, tracking=True)
    for a, b in zip(many, full):
        _same(a, b)
    assert [m["outcome"] for m in many] == ["walking", "fell", "fell", "fell", "walking", "fell"]
    assert [m["n_cycles"] for m in many] == [8, 0, 5, 0, 6, 0]  # the one that fell inside its record: 5 cycles
    assert many[1]["events"]["right_hc_steps"].size == 1  # its last touchdown before the record, as marked in full
    assert many[1]["seconds"] == pytest.approx(5200 * w.dt)
    walked = gait.gait_metrics_batch([cfg] * 3, w, {k: v[0::2] for k, v in recs.items()}, ["none"] * 3,
                                     [s for _, s in mix[0::2]])
    for a, b in zip(walked, many[0::2]):  # the walking cases' metrics, with the ended ones or without
        _same(a, b)


def test_batched_heel_contacts_are_those_of_the_event_lists(w, cfg):
    """The heel contacts and toe-offs marked on the batch's samples are :func:`gait.heel_contacts` of each
    case's event lists (the rule written per event), chatter and events inside one sample included."""
    for r, s in _cases(w, cfg):
        m = gait.gait_metrics(cfg, w, r, "none", start_step=s)["events"]
        for leg, (hk, tk) in enumerate((("right_hc_steps", "right_to_steps"), ("left_hc_steps", "left_to_steps"))):
            td, lo = gait.events(r, leg)
            hc, to = gait.heel_contacts(td[td >= s], lo, w.dt, cfg.ground.min_swing_s)
            np.testing.assert_array_equal(m[hk], hc)
            np.testing.assert_array_equal(m[tk], to)


def test_interpolation_of_every_case_is_numpys():
    """``_interp_cases`` is ``np.interp`` of each case and channel, to the bit: outside the samples, on a
    sample, and on a frozen tail (repeated sample steps)."""
    rng = np.random.default_rng(3)
    xp = np.cumsum(rng.integers(1, 4, (3, 40)), 1)
    xp[1, 30:] = xp[1, 29]  # frozen after sample 29
    fp = rng.standard_normal((3, 40, 2)).astype(np.float32)
    fp[1, 30:] = fp[1, 29]
    q = np.concatenate([rng.uniform(-5, xp.max() + 5, (3, 50)), xp[:, ::7].astype(float)], 1)
    out = gait._interp_cases(q, xp, fp)
    for c in range(3):
        for k in range(2):
            np.testing.assert_array_equal(out[c, :, k], np.interp(q[c], xp[c], fp[c, :, k]))


def test_rebuild_equals_a_build_of_the_changed_data():
    """``schema.rebuild`` of a built config with changes equals building the changed mapping; a bad value is
    refused naming its field, and so is a change that only the whole config's check refuses."""
    data = config.load_dict(ROOT / "configs" / "default.toml")
    base = config.config_from_dict(data)
    changes = {"controller": {"sigma": 0.4}, "muscles": {"SO": {"f_max_N": 3000.0}}, "sim": {"dt_s": 0.0005}}
    changed = config.config_from_dict({**data, **{k: {**data.get(k, {}), **v} for k, v in changes.items()
                                                  if k != "muscles"},
                                       "muscles": {**data["muscles"], "SO": {**data["muscles"]["SO"], "f_max_N": 3000.0}}})
    assert schema.rebuild(base, changes) == changed
    assert schema.rebuild(base, changes).controller.sigma == 0.4 and base.controller.sigma != 0.4  # base untouched
    with pytest.raises(ConfigError, match=r"controller\.sigma"):
        schema.rebuild(base, {"controller": {"sigma": -1.0}})
    with pytest.raises(ConfigError, match="unknown key 'controller.sigmaa'"):
        schema.rebuild(base, {"controller": {"sigmaa": 0.4}})
    with pytest.raises(ConfigError, match="sim.backend"):  # the fused backend needs the planar dynamics
        schema.rebuild(base, {"sim": {"backend": "pallas", "dynamics": "mjx"}})


@pytest.mark.parametrize("spec", ["calibrate.toml", "calibrate_human.toml", "calibrate_robust.toml"])
def test_a_candidates_config_is_that_of_its_mapping(spec):
    """A generation's candidates, made from the built base walker, equal their mappings built whole (the
    spec's overrides and every kind of parameter: set, scale, scale_pair), at the corners of the cube too."""
    calib = calibrate.load_spec(ROOT / "configs" / spec)
    rng = np.random.default_rng(7)
    n = len(calib.params)
    X = np.concatenate([rng.uniform(0, 1, (20, n)), np.zeros((1, n)), np.ones((1, n))])
    made = calibrate._candidate_configs(calib, X)
    for x, c in zip(X, made):
        assert c == config.config_from_dict(calibrate.candidate_dict(calib, calib.base, x))


def test_an_evaluation_keeps_the_tracking_rms_unless_a_search_leaves_it_out(w, cfg):
    """``evaluate_jobs`` (``mjx-walker modes``, a search's generations) measures the tracking RMS of its recorded
    cases; a search's generations (``tracking=False``) leave it out and nothing else."""
    jobs = [calibrate.Job(cfg, "none", 0.0, 0.2, metrics=True), calibrate.Job(cfg, "both", 0.0, 0.2)]
    with_t, _ = calibrate.evaluate_jobs(w, jobs, 0.1, 0.01)
    without, _ = calibrate.evaluate_jobs(w, jobs, 0.1, 0.01, tracking=False)
    assert "tracking_rms_deg" in with_t[0]["metrics"] and "metrics" not in with_t[1]
    assert with_t[0]["metrics"].keys() - without[0]["metrics"].keys() == {"tracking_rms_deg"}
