"""The calibration search: spec validation, the gain-preserving parameterisation, the objective's
ordering, and an end-to-end tiny search that resumes without losing finished generations."""

from __future__ import annotations

import csv
import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from mjx_walker.experiments import calibrate
from mjx_walker.config import walker_config as config
from mjx_walker.model import muscles
from mjx_walker.config.walker_config import ConfigError

ROOT = Path(__file__).resolve().parents[1]
CALIB = ROOT / "configs" / "calibrate.toml"


@pytest.mark.parametrize("path", [CALIB, ROOT / "configs" / "calibrate_refine.toml",
                                  ROOT / "configs" / "calibrate_ensemble.toml", ROOT / "configs" / "calibrate_robust.toml",
                                  ROOT / "configs" / "calibrate_human.toml",
                                  *sorted((ROOT / "configs" / "calibration").glob("*_calibrate.toml"))])
def test_shipped_calibration_specs_load(path):
    spec = calibrate.load_spec(path)
    assert spec.params and spec.base_config.is_file()


def _write(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(CALIB.read_text().replace('base_config = "substitute_gains.toml"',
                                           f'base_config = "{ROOT / "configs" / "substitute_gains.toml"}"') + text)
    return p


def _tiny_spec(horizons: str) -> str:
    """calibrate.toml cut down to a search of seconds: population 4, one generation, these horizons."""
    return (CALIB.read_text()
            .replace('base_config = "substitute_gains.toml"', f'base_config = "{ROOT / "configs" / "substitute_gains.toml"}"')
            .replace("population = 512", "population = 4").replace("max_generations = 60", "max_generations = 1")
            .replace("horizons_s = [3.0, 6.0, 12.0, 20.0, 30.0, 60.0]", f"horizons_s = {horizons}")
            .replace("settle_s = 5.0", "settle_s = 0.1").replace("record_last_s = 10.0", "record_last_s = 1.0"))


def test_spec_errors_name_the_field(tmp_path):
    with pytest.raises(ConfigError, match="unknown key 'param\\[21\\].populaton'"):
        calibrate.load_spec(_write(tmp_path, "\npopulaton = 3\n"))  # lands in the last [[param]] table
    top = CALIB.read_text().replace("seed = 1", "seed = 1\npopulaton = 3", 1).replace(
        '"substitute_gains.toml"', f'"{ROOT / "configs" / "substitute_gains.toml"}"')
    (tmp_path / "t.toml").write_text(top)
    with pytest.raises(ConfigError, match="unknown key 'populaton'"):
        calibrate.load_spec(tmp_path / "t.toml")
    bad = CALIB.read_text().replace("population = 512", "population = 2")
    (tmp_path / "b.toml").write_text(bad.replace('"substitute_gains.toml"', f'"{ROOT / "configs" / "substitute_gains.toml"}"'))
    with pytest.raises(ConfigError, match=r"population = 2: must be an integer in \[4, 100000\]"):
        calibrate.load_spec(tmp_path / "b.toml")
    p = _write(tmp_path, '\n[[param]]\nkey = "muscles.SO.f_maxN"\nkind = "scale"\nlo = 0.5\nhi = 2.0\n')
    with pytest.raises(ConfigError, match="f_maxN"):
        calibrate.load_spec(p)
    q = CALIB.read_text().replace("speed_m_s = 1.42", "sped_m_s = 1.42").replace(
        '"substitute_gains.toml"', f'"{ROOT / "configs" / "substitute_gains.toml"}"')
    (tmp_path / "q.toml").write_text(q)
    with pytest.raises(ConfigError, match="did you mean 'speed_m_s'"):
        calibrate.load_spec(tmp_path / "q.toml")


def test_every_candidate_keeps_the_ankle_gain_statement():
    """scale_pair moves F-bar and L-bar together: random candidates keep the four Sec. 3.2 gains exactly."""
    spec = calibrate.load_spec(CALIB)
    base = config.load_dict(spec.base_config)
    g0 = muscles.ankle_gains(config.config_from_dict(base))
    rng = np.random.default_rng(0)
    so = []
    for _ in range(5):
        cfg = config.config_from_dict(calibrate.candidate_dict(spec, base, rng.uniform(0, 1, len(spec.params))))
        g = muscles.ankle_gains(cfg)
        for k in g0:
            assert g[k] == pytest.approx(g0[k], rel=1e-12)
        so.append(cfg.muscle("SO").f_max_N * cfg.muscle("SO").arm_ankle_m)
    assert np.ptp(so) > 1.0  # while the plantarflexor torque capacity does change


def test_objective_ranks_survival_first():
    spec = calibrate.load_spec(CALIB)
    good = {"speed_m_s": 1.42, "cycle_s": 1.0, "duty_factor": 0.59, "rms_deg": {"hip": 1, "knee": 1, "ankle": 1},
            "grf_peaks_bw": {"first": 1.1, "second": 1.1}, "grf_x_peak_bw": 0.2, "grf_rms_bw": {"vertical": 0.05},
            "touchdowns_per_stride": 1.0, "left_touchdowns_per_stride": 1.0}
    res = lambda t, m: {"t_survived": {"none": t}, "total_s": 10.0, "metrics": m}
    j_full, j_fell, j_bad = (calibrate.objective(spec, res(10.0, good), ("none",)),
                             calibrate.objective(spec, res(5.0, good), ("none",)),
                             calibrate.objective(spec, res(10.0, dict(good, speed_m_s=0.5)), ("none",)))
    assert j_full < j_bad < j_fell
    assert calibrate.objective(spec, res(10.0, None), ("none",)) > j_full  # unmeasurable gait: capped terms


def test_tiny_search_runs_and_resumes(tmp_path):
    """Two generations in two calls (the second resumes): history keeps generation 1 as written."""
    text = _tiny_spec("[0.3, 0.6]")
    p = tmp_path / "tiny.toml"
    p.write_text(text)
    out = tmp_path / "run"
    calibrate.calibrate(p, out, log=lambda m: None)
    rows1 = list(csv.DictReader(open(out / "history.csv")))
    assert len(rows1) == 1 and (out / "best.toml").is_file() and (out / "state.pkl").is_file()
    with pytest.raises(ConfigError, match="--resume"):
        calibrate.calibrate(p, out, log=lambda m: None)
    p.write_text(text.replace("max_generations = 1", "max_generations = 2"))
    calibrate.calibrate(p, out, resume=True, log=lambda m: None)
    rows2 = list(csv.DictReader(open(out / "history.csv")))
    assert len(rows2) == 2 and rows2[0] == rows1[0]
    best = config.load_config(out / "best.toml")  # a full walker config that `walk --config` takes
    assert best.outcome.stall_window_s == 0.0  # the search-only stall rule is not carried into it


def test_outputs_are_written_beside_the_next_generation_in_order_and_their_errors_stop_the_search(tmp_path,
                                                                                                 monkeypatch):
    """A generation's outputs are written on the writer thread while the next generation runs, one after
    another in generation order, each from its own generation's state; the search returns with the last
    written; a write that fails stops the search with its error."""
    import pickle
    import threading

    p = tmp_path / "tiny.toml"
    p.write_text(_tiny_spec("[0.3]").replace("max_generations = 1", "max_generations = 3"))
    seen, real = [], calibrate._write_outputs

    events, evaluate = [], calibrate.evaluate_jobs

    def spy(out, st, calib, plot, blob):
        seen.append((threading.current_thread().name, st["history"][-1]["generation"], len(st["history"]),
                     pickle.loads(blob)["generation"], plot))
        events.append(("written", st["history"][-1]["generation"]))
        real(out, st, calib, plot, blob)

    def evaluating(*a, on_rollout=None, **k):
        def started():
            events.append(("rollout", sum(e[0] == "rollout" for e in events) + 1))
            on_rollout()
        return evaluate(*a, on_rollout=started, **k)

    monkeypatch.setattr(calibrate, "_write_outputs", spy)
    monkeypatch.setattr(calibrate, "evaluate_jobs", evaluating)
    calibrate.calibrate(p, tmp_path / "run", log=lambda m: None)
    assert [s[1:4] for s in seen] == [(1, 1, 1), (2, 2, 2), (3, 3, 3)]
    # each generation's outputs written once the next rollout had started (not beside its ask and batch)
    assert events.index(("written", 1)) > events.index(("rollout", 2))
    assert events.index(("written", 2)) > events.index(("rollout", 3)) and events[-1] == ("written", 3)
    assert all(s[0].startswith("mjx-walker-calibrate-outputs") for s in seen)
    assert seen[0][4] and seen[-1][4]  # convergence.png after the first generation and at the end
    assert len(list(csv.DictReader(open(tmp_path / "run" / "history.csv")))) == 3
    with open(tmp_path / "run" / "state.pkl", "rb") as fh:
        assert pickle.load(fh)["generation"] == 3

    def broken(out, st, calib, plot, blob):
        raise OSError("disk full")

    monkeypatch.setattr(calibrate, "_write_outputs", broken)
    with pytest.raises(OSError, match="disk full"):
        calibrate.calibrate(p, tmp_path / "run2", log=lambda m: None)


def test_the_outputs_writer_reports_a_write_that_failed_unchecked_when_it_closes():
    """After an interrupt the search closes its writer without checking it: a failed write is a warning then."""
    w = calibrate._Writer()

    def fail(what):
        def write():
            raise OSError(what)
        return write

    w.submit(fail("disk full"))
    with pytest.warns(RuntimeWarning, match="not written: OSError: disk full"):
        w.close()
    # a write waits to be released (the next rollout's start), or checked
    w, ran = calibrate._Writer(), []
    w.submit(lambda: ran.append(1))
    time.sleep(0.2)
    assert ran == []
    w.release()
    w.check()
    assert ran == [1]
    w.close()
    # checked: the first failure is raised, the one after it is left for close to report
    w = calibrate._Writer()
    w.submit(fail("first"))
    w.submit(fail("second"))
    with pytest.raises(OSError, match="first"):
        w.check()
    with pytest.warns(RuntimeWarning, match="OSError: second"):
        w.close()


def test_model_sections_cannot_be_searched(tmp_path):
    """Body, joint and sim values define the compiled model shared by a batch: searching one is refused."""
    p = _write(tmp_path, '\n[[param]]\nkey = "body.thigh_length_m"\nkind = "set"\nlo = 0.3\nhi = 0.4\n')
    with pytest.raises(ConfigError, match="body.thigh_length_m.*compiled model"):
        calibrate.load_spec(p)
    # a single compiled key outside those sections is named as the key (its section's other keys are searchable)
    p = _write(tmp_path, '\n[[param]]\nkey = "delays.buffer_ms"\nkind = "set"\nlo = 30.0\nhi = 40.0\n')
    with pytest.raises(ConfigError, match="'delays.buffer_ms' defines the compiled model"):
        calibrate.load_spec(p)
    spec = calibrate.load_spec(CALIB)
    a = config.load_config(spec.base_config)
    b = config.load_config(spec.base_config, {"body.thigh_length_m": 0.35})
    from mjx_walker.model import walker
    with pytest.raises(ConfigError, match=r"differs from the compiled model in \[body\]: cases of one batch must share"):
        calibrate.evaluate_jobs(walker.make_walker(a), [calibrate.Job(a, "none", 0.0, 0.01),
                                                        calibrate.Job(b, "none", 0.0, 0.01)], 1.0, 0.005)


@pytest.mark.slow
def test_several_seeds_share_one_batch_and_keep_their_own_outputs(tmp_path):
    """--seeds: independent searches (each its own folder, history and best config) in one rollout per
    generation; different seeds sample different candidates."""
    text = _tiny_spec("[0.3]")
    p = tmp_path / "tiny.toml"
    p.write_text(text)
    best = calibrate.calibrate(p, tmp_path / "run", seeds=[1, 2], log=lambda m: None)
    assert len(best) == 2
    for k in (1, 2):
        d = tmp_path / "run" / f"seed-{k}"
        assert (d / "best.toml").is_file() and (d / "history.csv").is_file() and (d / "state.pkl").is_file()
    assert best[0]["u"] != best[1]["u"]
    with pytest.raises(ConfigError, match="--seeds"):
        calibrate.parse_seeds("3-1", 0)
    assert calibrate.parse_seeds("1-3,7", 0) == [1, 2, 3, 7]


@pytest.mark.slow
def test_several_specs_share_one_batch_each_as_if_alone(tmp_path):
    """Several specs (e.g. one stage from each ensemble walker) in one rollout per generation: each search
    gets its own folder, and the same candidates and objective values as when it runs alone; specs that
    would not share the batch are refused before any simulation."""
    a = tmp_path / "a.toml"
    a.write_text(_tiny_spec("[0.3]"))
    b = tmp_path / "b.toml"
    b.write_text(_tiny_spec("[0.3]").replace(f'{ROOT / "configs" / "substitute_gains.toml"}',
                                              f'{ROOT / "configs" / "calibration" / "stage1_best.toml"}').replace("seed = ", "seed = 1"))
    both = calibrate.calibrate([a, b], tmp_path / "both", log=lambda m: None)
    alone = [calibrate.calibrate(p, tmp_path / p.stem, log=lambda m: None)[0] for p in (a, b)]
    for rec, ref, stem in zip(both, alone, ("a", "b")):
        assert (tmp_path / "both" / stem / "best.toml").is_file()
        assert rec["u"] == ref["u"]
        assert rec["J"] == pytest.approx(ref["J"], rel=1e-9, abs=1e-9)
    assert both[0]["u"] != both[1]["u"]  # two bases, two searches
    # --bases: one spec searched from each walker, as the specs that name them (same seed here: spec b's
    # seed is 11, a's 1, so compare a's search from both bases against a alone and b's base under a's seed)
    via = calibrate.calibrate(a, tmp_path / "via", bases=[ROOT / "configs" / "substitute_gains.toml",
                                                          "calibration/stage1_best"], log=lambda m: None)
    assert (tmp_path / "via" / "substitute_gains" / "best.toml").is_file()
    assert (tmp_path / "via" / "stage1_best" / "best.toml").is_file()
    assert via[0]["u"] == alone[0]["u"] and via[0]["J"] == pytest.approx(alone[0]["J"], rel=1e-9, abs=1e-9)
    assert via[1]["u"] != via[0]["u"]
    with pytest.raises(ConfigError, match="--bases .*default.toml.*outside"):  # default lies outside a bound
        calibrate.calibrate(a, tmp_path / "bad0", bases=["default"], log=lambda m: None)
    c = tmp_path / "c" / "a.toml"
    c.parent.mkdir()
    c.write_text(_tiny_spec("[0.3]").replace("record_interval_s = 0.005", "record_interval_s = 0.01"))
    with pytest.raises(ConfigError, match="record_interval_s.*share their recording"):
        calibrate.calibrate([b, c], tmp_path / "bad", log=lambda m: None)
    with pytest.raises(ConfigError, match="its own file name"):
        calibrate.calibrate([a, c], tmp_path / "bad2", log=lambda m: None)


def test_robust_spec_pushes_are_cases_of_the_batch():
    """The robust walker's spec adds the paper's two Fig. 6 pushes as constraints (both resets, 30 %)."""
    spec = calibrate.load_spec(ROOT / "configs" / "calibrate_robust.toml")
    pushes = [(q.mode, q.magnitude_N, q.timing_pct, q.duration_s) for q in spec.spec.push]
    assert pushes == [("both", -140.0, 30.0, 0.1), ("both", 60.0, 30.0, 0.1)]
    res = {"t_survived": {"none": 10.0}, "total_s": 10.0, "metrics": None}
    j_ok = calibrate.objective(spec, dict(res, push_frac=[1.0, 1.0]), ("none",))
    j_fell = calibrate.objective(spec, dict(res, push_frac=[0.2, 1.0]), ("none",))
    assert j_fell - j_ok == pytest.approx(spec.spec.objective.w_push * 0.8)


def test_a_key_searched_by_two_params_is_refused_naming_both(tmp_path):
    """Two params on one key: the later would overwrite the earlier, a search coordinate that moves nothing."""
    dup = '[[param]]\nname = "the knee offset again"\nkeys = ["reference.offset_knee_rad"]\nkind = "set"\nlo = -0.15\nhi = 0.15\n'
    with pytest.raises(ConfigError, match=r"param\[\d+\]: 'reference.offset_knee_rad' is searched by param\[1\] already"):
        calibrate.load_spec(_write(tmp_path, dup))


def test_a_base_walker_outside_a_bound_is_refused_not_moved(tmp_path):
    """The search starts exactly at the base walker: a base value outside its bounds is an error naming
    the parameter and the bounds (it used to be clamped, which started the search from another walker)."""
    text = (ROOT / "configs" / "calibrate_ensemble.toml").read_text().replace(
        'base_config = "default.toml"', f'base_config = "{ROOT / "configs" / "default.toml"}"')
    p = tmp_path / "e.toml"
    p.write_text(text.replace("lo = 0.5\nhi = 1.6", "lo = 0.5\nhi = 1.2"))
    with pytest.raises(ConfigError, match=r"init.joint_velocity_scale = 1.30853 .* outside \[lo, hi\] = \[0.5, 1.2\]"):
        calibrate.load_spec(p)
    p.write_text(text)
    spec = calibrate.load_spec(p)
    d = calibrate.candidate_dict(spec, spec.base, calibrate.x0_of(spec, spec.base))
    for prm in spec.params:  # x0 reproduces every searched value of the base
        for k in prm.all_keys:
            assert config.get_dotted(d, k) == pytest.approx(config.get_dotted(spec.base, k), rel=1e-12, abs=1e-15)


GOOD = {"speed_m_s": 1.42, "cycle_s": 1.0, "duty_factor": 0.59, "rms_deg": {"hip": 1, "knee": 1, "ankle": 1},
        "grf_peaks_bw": {"first": 1.1, "second": 1.1}, "grf_x_peak_bw": 0.2, "grf_rms_bw": {"vertical": 0.05},
        "touchdowns_per_stride": 1.0, "left_touchdowns_per_stride": 1.0}


def _res(**change):
    modes = config.RESET_MODES
    r = {"t_survived": {m: 70.0 for m in modes}, "total_s": 70.0, "outcome": {m: "walking" for m in modes},
         "metrics": GOOD, "metrics_by_mode": {m: dict(GOOD) for m in modes}, "push_frac": [1.0, 1.0]}
    r.update(change)
    return r


def test_acceptance_needs_every_mode_every_bar_and_every_push():
    spec = calibrate.load_spec(ROOT / "configs" / "calibrate_robust.toml").spec
    modes = config.RESET_MODES
    ok = lambda r, last=True, m=modes: calibrate.accepted_candidate(spec, r, last, m)
    assert ok(_res())
    assert not ok(_res(), last=False)  # only at the last horizon
    assert not ok(_res(), m=("none",))  # every mode counted
    assert not ok(_res(outcome=dict(_res()["outcome"], off="stalled")))
    by = _res()["metrics_by_mode"]
    assert not ok(_res(metrics_by_mode=dict(by, both=dict(GOOD, grf_peaks_bw={"first": 1.45, "second": 1.1}))))
    assert not ok(_res(metrics_by_mode=dict(by, contact=dict(GOOD, speed_m_s=1.26))))
    assert not ok(_res(metrics_by_mode={m: by[m] for m in modes[:3]}))  # a mode without metrics
    assert not ok(_res(push_frac=[1.0, 0.99]))  # a push not survived to the end


def test_gait_terms_over_all_modes_are_their_mean():
    spec = calibrate.load_spec(ROOT / "configs" / "calibrate_ensemble.toml").spec
    assert spec.gait_modes == "all" and spec.stop_on_accept
    modes = config.RESET_MODES
    slow = dict(GOOD, speed_m_s=1.32)  # 1 tolerance off the 1.42 target: 1.0 of J per mode it is in
    base = calibrate.objective(spec, _res(push_frac=[]), modes)
    one = calibrate.objective(spec, _res(push_frac=[], metrics_by_mode=dict(_res()["metrics_by_mode"], off=slow)), modes)
    assert one - base == pytest.approx(1.0 / 4)
    none_only = dataclasses.replace(spec, gait_modes="none")  # the 'none' case's gait alone
    assert calibrate.objective(none_only, _res(push_frac=[], metrics_by_mode=dict(_res()["metrics_by_mode"], off=slow)),
                               modes) == pytest.approx(base)


def test_bar_term_counts_the_distance_outside_each_bar():
    spec = calibrate.load_spec(ROOT / "configs" / "calibrate_ensemble.toml").spec
    assert spec.objective.w_bars == 100.0
    assert calibrate.bar_excess(GOOD) == 0.0  # inside every bar
    lo, hi = calibrate.GAIT_BARS["speed_m_s"]
    assert calibrate.bar_excess(dict(GOOD, speed_m_s=lo - 0.03)) == pytest.approx(0.03 / (hi - lo))
    assert calibrate.bar_excess(dict(GOOD, speed_m_s=-5.0)) == 1.0  # at most 1 per bar
    assert calibrate.bar_excess(None) == len(calibrate.GAIT_BARS)  # nothing measurable: every bar missed
    modes = config.RESET_MODES
    slow = dict(GOOD, speed_m_s=lo - 0.03)
    a = calibrate.objective(spec, _res(push_frac=[]), modes)
    b = calibrate.objective(spec, _res(push_frac=[], metrics_by_mode=dict(_res()["metrics_by_mode"], both=slow)), modes)
    target_part = ((1.42 - slow["speed_m_s"]) / 0.1) ** 2 / 4  # the fit to the data's target, one mode of four
    assert b - a == pytest.approx(target_part + 100.0 * 0.03 / (hi - lo) / 4)


def test_horizontal_grf_terms_come_from_the_metrics_and_score_the_stage3_spec():
    """grf_rms_horizontal and grf_x_sign_changes are read from a mode's metrics; the horizontal-GRF stage
    scores them (each tolerance off its target adds 1 to J per mode it is in) and holds every mode to the
    horizontal bars."""
    gx = {"braking_peak_bw": -0.2, "propulsion_peak_bw": 0.22, "in_band_fraction": 0.9, "sign_changes": 1,
          "braking_then_propulsion": True}
    m = dict(GOOD, grf_rms_bw={"vertical": 0.05, "horizontal": 0.07}, grf_x_stance=gx)
    t = calibrate.gait_terms(m)
    assert t["grf_rms_horizontal"] == 0.07 and t["grf_x_sign_changes"] == 1.0
    assert np.isnan(calibrate.gait_terms(GOOD)["grf_x_sign_changes"])  # no stance curve: not measurable
    spec = calibrate.load_spec(ROOT / "configs" / "calibration" / "human_grfx_calibrate.toml").spec
    assert spec.grf_x_bars and spec.gait_modes == "all"
    modes = config.RESET_MODES
    good = {k: dict(m, grf_rms_bw={"vertical": 0.0, "horizontal": 0.0}) for k in modes}
    base = calibrate.objective(spec, _res(push_frac=[], metrics_by_mode=good), modes)
    wiggly = dict(good, off=dict(good["off"], grf_x_stance=dict(gx, sign_changes=3)))
    assert calibrate.objective(spec, _res(push_frac=[], metrics_by_mode=wiggly), modes) - base == pytest.approx(
        ((3 - 1) / 2.0) ** 2 / 4)


def test_overrides_are_checked_together(tmp_path):
    """A search's overrides make one config: the fused backend with the planar dynamics it needs is valid,
    the fused backend alone is refused naming the field."""
    both = '\n"sim.dynamics" = "planar"\n"sim.backend" = "pallas"\n'
    for text, ok in ((both, True), ('\n"sim.backend" = "pallas"\n', False)):
        p = tmp_path / "o.toml"
        p.write_text(CALIB.read_text().replace('base_config = "substitute_gains.toml"',
                                               f'base_config = "{ROOT / "configs" / "substitute_gains.toml"}"')
                     .replace("[overrides]\n", "[overrides]" + text))
        if ok:
            assert calibrate.load_spec(p).spec.overrides["sim.backend"] == "pallas"
        else:
            with pytest.raises(ConfigError, match="sim.backend"):
                calibrate.load_spec(p)


def test_a_scale_of_a_pattern_multiplies_every_coefficient_and_set_is_refused(tmp_path):
    """kind 'scale' on a list-valued key (a muscle's feedforward pattern) multiplies each element by the
    factor; the start (u of factor 1) is the base pattern itself; kind 'set' of a list is an error."""
    base_cfg = ROOT / "configs" / "calibration" / "human_feedforward_s050.toml"
    spec_text = (CALIB.read_text().split("[[param]]")[0]
                 .replace('base_config = "substitute_gains.toml"', f'base_config = "{base_cfg}"')
                 + '[[param]]\nkeys = ["feedforward.SO", "feedforward.GC"]\nkind = "scale"\nlo = 0.5\nhi = 2.0\n')
    p = tmp_path / "c.toml"
    p.write_text(spec_text)
    spec = calibrate.load_spec(p)
    base = config.load_dict(spec.base_config)
    for u in (0.0, 1.0, 0.3):
        d = calibrate.candidate_dict(spec, base, np.asarray([u]))
        f = spec.params[0].value(u)
        for m in ("SO", "GC"):
            np.testing.assert_allclose(d["feedforward"][m], np.asarray(base["feedforward"][m]) * f, rtol=1e-15)
        assert d["feedforward"]["TA"] == base["feedforward"]["TA"]
        config.config_from_dict(d)  # still a valid walker config
    x0 = calibrate.x0_of(spec, base)
    assert spec.params[0].value(x0[0]) == pytest.approx(1.0, rel=1e-12)
    p.write_text(spec_text.replace('kind = "scale"', 'kind = "set"'))
    with pytest.raises(ConfigError, match="with a scale kind only"):
        calibrate.load_spec(p)


def test_bench_calibrate_row_times_generations_at_the_last_horizon(tmp_path):
    """``mjx-walker bench --calibrate SPEC``: that many generations of the search at its last horizon (a
    two-horizon spec still runs the last from the first generation), each generation's wall apart, the
    spec's file untouched; the row's generation time is that of a generation after the first."""
    import json

    from mjx_walker.cli import main
    text = _tiny_spec("[0.2, 0.4]").replace("modes_from_horizon_s = 12.0", "modes_from_horizon_s = 0.4")
    p = tmp_path / "tiny.toml"
    p.write_text(text)
    out = tmp_path / "bench.json"
    assert main(["bench", "--batches", "--mujoco-c", "0", "--calibrate", str(p),
                 "--generations", "2", "--set", "outcome.stall_window_s=1.0", "--out", str(out), "--quiet"]) == 0
    rows = json.loads(out.read_text())
    assert [r["engine"] for r in rows] == ["mjx-calibrate"]  # no batch given: no raw row
    row = rows[0]
    assert row["generations"] == 2 and row["horizon_s"] == 0.4 and row["n_modes"] == 4
    assert row["batch"] == 4 * 4  # population 4 in the four modes, every generation
    assert len(row["generation_s_each"]) == 2 and row["generation_s"] == row["generation_s_each"][1] > 0
    assert row["overrides"]["outcome.stall_window_s"] == 1.0
    assert p.read_text() == text
    # one row a horizon, each in the modes the search gives it (one below modes_from_horizon_s)
    assert main(["bench", "--batches", "--mujoco-c", "0", "--calibrate", str(p), "--calibrate-horizons", "0.2", "0.4",
                 "--generations", "2", "--out", str(out), "--quiet"]) == 0
    rows = json.loads(out.read_text())
    assert [(r["horizon_s"], r["n_modes"], r["batch"]) for r in rows] == [(0.2, 1, 4), (0.4, 4, 16)]
    with pytest.raises(SystemExit):
        main(["bench", "--batches", "--calibrate", str(p), "--calibrate-horizons", "0", "--out", str(out)])
