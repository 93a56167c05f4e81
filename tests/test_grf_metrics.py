"""The horizontal GRF over stance as a gait metric (``analysis.gait.horizontal_grf_stance``) and its bars
(``calibrate.GRF_X_BARS``): peaks, the fraction inside Winter's mean +- 2 SD, persistent sign changes,
the stance taken from heel contact to toe-off of a recorded run, and the bars as a separate group."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mjx_walker.analysis import gait
from mjx_walker.config import walker_config as config
from mjx_walker.experiments import calibrate
from mjx_walker.model import reference

ROOT = Path(__file__).resolve().parents[1]
N = gait.STANCE_POINTS
S = np.linspace(0.0, 1.0, N)  # % stance / 100


def _two_lobes(brake=-0.2, propel=0.22):
    """One braking lobe (first half of stance) and one propulsive lobe (second half), a sine each."""
    return np.where(S < 0.5, brake * np.sin(2 * np.pi * S), -propel * np.sin(2 * np.pi * S))


def _norm():
    mean, sd, _ = gait.normative_stance_x(N, 0.0)
    return mean, sd


def test_two_lobe_curve_gives_its_peaks_and_one_crossing():
    fx = _two_lobes()
    mean, sd = _norm()
    m = gait.horizontal_grf_stance(fx, mean, sd)
    assert m["braking_peak_bw"] == pytest.approx(-0.2, abs=1e-12)
    assert m["propulsion_peak_bw"] == pytest.approx(0.22, abs=1e-12)
    assert m["sign_changes"] == 1 and m["braking_then_propulsion"]
    assert gait.sign_phases(fx) == [-1, 1]


def test_the_normative_mean_lies_inside_its_own_band_with_winters_peaks():
    mean, sd, to = gait.normative_stance_x(N, 10.0 / (56.7 * 9.81))
    m = gait.horizontal_grf_stance(mean, mean, sd)
    assert m["in_band_fraction"] == 1.0
    assert m["sign_changes"] == 1 and m["braking_then_propulsion"]
    nv = reference.normative()
    assert m["braking_peak_bw"] == pytest.approx(nv["grf_x_BW_mean"].min(), abs=0.01)
    assert m["propulsion_peak_bw"] == pytest.approx(nv["grf_x_BW_mean"].max(), abs=0.01)
    # the normative toe-off is where its mean vertical GRF falls to the lift-off threshold: about 63 % of the cycle
    assert 0.6 < to < 0.66
    # the first half of stance 3 SD off the mean: only the second half inside the band
    off = mean + np.where(S < 0.5, 3.0 * sd, 0.0)
    assert gait.horizontal_grf_stance(off, mean, sd)["in_band_fraction"] == pytest.approx(np.mean(S >= 0.5))


def test_four_sign_changes_are_flagged():
    fx = -0.2 * np.sin(5 * np.pi * S)  # -, +, -, +, -: five phases of 20 % each
    m = gait.horizontal_grf_stance(fx, *_norm())
    assert m["sign_changes"] == 4 and not m["braking_then_propulsion"]
    assert gait.sign_phases(fx) == [-1, 1, -1, 1, -1]
    # propulsion first, then braking: one change, but not the walking pattern
    m = gait.horizontal_grf_stance(-_two_lobes(), *_norm())
    assert m["sign_changes"] == 1 and not m["braking_then_propulsion"]


def test_short_excursions_across_zero_are_not_phases():
    fx = _two_lobes()
    chatter = fx.copy()
    chatter[0] = 0.05  # a heel-strike spike forward, one sample
    chatter[20:22] = 0.01  # a 2-sample blip across zero inside braking (2 % of stance: not more)
    chatter[70] = -0.01  # a one-sample dip inside propulsion
    assert gait.horizontal_grf_stance(chatter, *_norm())["sign_changes"] == 1
    assert gait.sign_phases(chatter) == [-1, 1]
    longer = fx.copy()
    longer[20:26] = 0.01  # 6 % of stance: a phase of its own (two more sign changes)
    assert gait.sign_phases(longer) == [-1, 1, -1, 1]
    # zeros do not change the sign: a curve resting at zero between its lobes still has one crossing
    flat = np.where((S > 0.45) & (S < 0.55), 0.0, fx)
    assert gait.sign_phases(flat) == [-1, 1]
    assert gait.sign_phases(np.zeros(N)) == [] and gait.horizontal_grf_stance(np.zeros(N), *_norm())["sign_changes"] == 0


def _record(w, cfg, stance_curve, cycles=8, stride=2000, stance=1200, every=10):
    """A synthetic record of a walker whose right foot is on the ground from each heel contact (every
    ``stride`` steps) for ``stance`` steps with the horizontal GRF ``stance_curve(s)`` (BW, s in [0, 1] of
    stance); the left foot half a stride later. Sampled every ``every`` steps like a recorder."""
    bw = cfg.body.mass_kg * cfg.body.gravity_m_s2
    steps = np.arange(0, cycles * stride + 1, every)
    ns = steps.size
    rec = {"step": steps, "outcome": np.zeros(ns, np.int32), "phi": np.zeros((ns, 2)),
           "qpos": np.zeros((ns, w.mj_model.nq)), "grf": np.zeros((ns, 2, 2))}
    rec["qpos"][:, w.index.root_qpos[0]] = 1.4 * steps * w.dt  # walking at 1.4 m/s
    for k in ("n_touchdown", "last_touchdown", "n_liftoff", "last_liftoff"):
        rec[k] = np.zeros((ns, 2), np.int64)
    for leg, start in ((0, 100), (1, 100 + stride // 2)):
        hc = np.arange(start, steps[-1], stride)
        to = hc + stance
        for key, ev in (("touchdown", hc), ("liftoff", to)):
            n = np.searchsorted(ev, steps, side="right")
            rec["n_" + key][:, leg] = n
            rec["last_" + key][:, leg] = np.where(n > 0, ev[np.maximum(n - 1, 0)], -1)
        if leg == 0:
            for a, b in zip(hc, to):
                on = (steps >= a) & (steps < b)
                s = (steps[on] - a) / (b - a)
                rec["grf"][on, 0, 0] = stance_curve(s) * bw
                rec["grf"][on, 0, 1] = np.sin(np.pi * s) * bw
    return rec


def test_gait_metrics_take_the_stance_from_heel_contact_to_toe_off(w, cfg):
    """The metric of a recorded run: the right foot's F_x from each heel contact to its toe-off, averaged
    on % stance. A record whose stance curve is Winter's normative mean gives that curve's metrics."""
    off_bw = cfg.ground.contact_off_N / (cfg.body.mass_kg * cfg.body.gravity_m_s2)
    mean, sd, _ = gait.normative_stance_x(N, off_bw)
    rec = _record(w, cfg, lambda s: np.interp(s, S, mean))
    m = gait.gait_metrics(cfg, w, rec, "none")
    assert m["cycle_source"] == "heel contact" and m["duty_factor"] == pytest.approx(0.6)
    gx = m["grf_x_stance"]
    want = gait.horizontal_grf_stance(mean, mean, sd)
    assert gx["in_band_fraction"] == 1.0 and gx["sign_changes"] == 1 and gx["braking_then_propulsion"]
    assert gx["braking_peak_bw"] == pytest.approx(want["braking_peak_bw"], abs=2e-3)  # sampled every 5 ms
    assert gx["propulsion_peak_bw"] == pytest.approx(want["propulsion_peak_bw"], abs=2e-3)
    # the four-phase stance of a scuffing foot
    m = gait.gait_metrics(cfg, w, _record(w, cfg, lambda s: -0.2 * np.sin(5 * np.pi * s)), "none")
    assert m["grf_x_stance"]["sign_changes"] == 4 and not m["grf_x_stance"]["braking_then_propulsion"]
    # nothing measurable: NaN, and the bars fail
    short = {k: v[:50] for k, v in rec.items()}
    gx = gait.gait_metrics(cfg, w, short, "none")["grf_x_stance"]
    assert np.isnan(gx["braking_peak_bw"]) and gx["braking_then_propulsion"] is None
    assert not calibrate.bars_met(calibrate.grf_x_bars({"grf_x_stance": gx}))


GOOD = {"speed_m_s": 1.42, "cycle_s": 1.0, "duty_factor": 0.59, "rms_deg": {"hip": 1, "knee": 1, "ankle": 1},
        "grf_peaks_bw": {"first": 1.1, "second": 1.1}, "grf_x_peak_bw": 0.2, "grf_rms_bw": {"vertical": 0.05},
        "touchdowns_per_stride": 1.0, "left_touchdowns_per_stride": 1.0,
        "grf_x_stance": {"braking_peak_bw": -0.2, "propulsion_peak_bw": 0.22, "in_band_fraction": 0.9,
                         "sign_changes": 1, "braking_then_propulsion": True}}


def _with(**gx):
    return dict(GOOD, grf_x_stance=dict(GOOD["grf_x_stance"], **gx))


def test_grf_x_bars_are_the_issues_bars():
    bars = calibrate.GRF_X_BARS
    assert bars["grf_x_in_band"][0] == 0.8
    assert bars["grf_x_braking"] == pytest.approx((-0.28, -0.12))
    assert bars["grf_x_propulsion"] == pytest.approx((0.14, 0.30))
    assert calibrate.bars_met(calibrate.grf_x_bars(GOOD))
    for bad in (_with(in_band_fraction=0.79), _with(braking_peak_bw=-0.29), _with(braking_peak_bw=-0.11),
                _with(propulsion_peak_bw=0.13), _with(propulsion_peak_bw=0.31),
                _with(sign_changes=3, braking_then_propulsion=False)):
        assert not calibrate.bars_met(calibrate.grf_x_bars(bad))
    # the terms are objective terms too (a search may target them)
    terms = calibrate.gait_terms(GOOD)
    assert (terms["grf_x_braking"], terms["grf_x_propulsion"], terms["grf_x_in_band"], terms["grf_x_brake_propel"]) \
        == (-0.2, 0.22, 0.9, 1.0)
    assert set(bars) <= set(calibrate.OBJECTIVE_TERMS)


def test_grf_x_bars_are_a_separate_group_counted_only_when_asked():
    """Acceptance without ``grf_x_bars`` is what it was (the shipped walkers' status does not change); with
    it, the horizontal-GRF bars count in acceptance and in the bar term."""
    spec = calibrate.load_spec(ROOT / "configs" / "calibrate_robust.toml").spec
    assert not spec.grf_x_bars  # off by default
    modes = config.RESET_MODES
    bad = _with(sign_changes=3, braking_then_propulsion=False)
    res = {"t_survived": {m: 70.0 for m in modes}, "total_s": 70.0, "outcome": {m: "walking" for m in modes},
           "metrics": bad, "metrics_by_mode": {m: dict(bad) for m in modes}, "push_frac": []}
    assert calibrate.accepted_candidate(spec, res, True, modes)
    strict = dataclasses.replace(spec, grf_x_bars=True)
    assert not calibrate.accepted_candidate(strict, res, True, modes)
    good = dict(res, metrics_by_mode={m: dict(GOOD) for m in modes})
    assert calibrate.accepted_candidate(strict, good, True, modes)
    assert calibrate.bar_excess(bad) == calibrate.bar_excess(GOOD) == 0.0
    assert calibrate.bar_excess(bad, grf_x=True) == 1.0  # one bar missed, by more than its width
    lo, hi = calibrate.GRF_X_BARS["grf_x_braking"]
    assert calibrate.bar_excess(_with(braking_peak_bw=lo - 0.016), grf_x=True) == pytest.approx(0.016 / (hi - lo))
    assert calibrate.bar_excess(None, grf_x=True) == len(calibrate.GAIT_BARS) + len(calibrate.GRF_X_BARS)
    assert set(calibrate.gait_bars(GOOD)) == set(calibrate.GAIT_BARS)  # the default group unchanged
