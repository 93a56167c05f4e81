"""Gait analysis of recorded rollouts: events, steady cycles and the metrics of ``metrics.json``.

Works on the numpy record dict of one case of :func:`mjx_walker.engine.rollout` (samples first). Definitions:

- touchdown / lift-off: the foot-contact events of the controller (hysteresis on the foot's vertical
  force, ``contact.foot_contact``), at their exact step.
- heel contact (HC): a touchdown after at least ``ground.min_swing_s`` in the air; other touchdowns
  are spurious (chatter, swing scuffing). Toe-off (TO): the last lift-off before the next HC.
- a gait cycle runs from one right HC to the next; the steady window is the last ``steady_cycles``
  complete cycles before the end of the run (or the fall). Without ground contact (fixed trunk) the
  cycles are the wraps of the right oscillator phase.
- GRF: the right foot's mean cycle in body weights; vertical peaks in the first and second half of
  stance; RMS against Winter's trial over the whole cycle (vertical and horizontal).
- horizontal GRF over stance (``grf_x_stance``, :func:`horizontal_grf_stance`): the right foot's F_x
  (BW, + forward) from each heel contact to its toe-off, resampled on % stance and averaged over the
  steady cycles; its braking (most negative) and propulsion (most positive) peaks, the fraction of
  stance inside Winter's normative mean +- 2 SD (``reference.normative``, on its own % stance, see
  :func:`normative_stance_x`), and its persistent sign changes (phases longer than
  :data:`GRF_X_MIN_PHASE` of stance; "one braking phase, then one propulsive phase" is exactly one,
  from negative to positive).
- joint-angle RMS: the right leg's mean cycle (resampled on 101 points of % cycle) against the
  measured curve at the same % cycle (``reference.winter_stride``), degrees. Tracking RMS: the
  instantaneous angles against the controller's own desired angles theta*(phi(t)).
"""

from __future__ import annotations

import math

import numpy as np

from mjx_walker.model import muscles
from mjx_walker.model import reference
from mjx_walker.config.walker_config import WalkerConfig
from mjx_walker.model.state import Outcome
from mjx_walker.model.walker import Walker


def event_steps(counts: np.ndarray, lasts: np.ndarray) -> np.ndarray:
    """Exact steps of the events a record saw, from an event counter and the step of its latest event
    (one value per sample; -1: none yet), sorted."""
    prev = np.concatenate([[0], counts[:-1]])
    return np.unique(lasts[(counts > prev) & (lasts >= 0)])


def events(rec: dict, leg: int) -> tuple[np.ndarray, np.ndarray]:
    """(touchdown_steps, liftoff_steps) of one foot (0 right, 1 left), exact steps, sorted."""
    return (event_steps(rec["n_touchdown"][:, leg], rec["last_touchdown"][:, leg]),
            event_steps(rec["n_liftoff"][:, leg], rec["last_liftoff"][:, leg]))


def heel_contacts(td: np.ndarray, lo: np.ndarray, dt: float, min_swing_s: float):
    """Heel contacts (touchdowns after a swing of >= min_swing_s) and the toe-off before each next HC."""
    hc = []
    for t in td:
        before = lo[lo < t]
        if before.size == 0 or (t - before[-1]) * dt >= min_swing_s:
            hc.append(t)
    hc = np.asarray(hc, dtype=np.int64)
    to = []
    for a, b in zip(hc[:-1], hc[1:]):
        inside = lo[(lo > a) & (lo < b)]
        to.append(inside[-1] if inside.size else -1)
    return hc, np.asarray(to, dtype=np.int64)


def phase_wraps(rec: dict, leg: int = 0) -> np.ndarray:
    """Steps at which the leg's oscillator phase wrapped from 2 pi to 0."""
    ph = rec["phi"][:, leg]
    idx = np.nonzero(np.diff(ph) < -np.pi)[0] + 1
    return rec["step"][idx]


def resample_cycles(rec: dict, values: np.ndarray, bounds: list[tuple[int, int]], n: int = 101) -> np.ndarray:
    """Resample ``values`` (samples, ...) onto n points of each cycle [a, b] (steps). -> (cycles, n, ...).
    One case of :func:`_resample_cases`."""
    ab = np.asarray(bounds, float).reshape(-1, 2)
    out = _resample_cases(np.asarray(rec["step"])[None], values.reshape(values.shape[0], -1)[None],
                          ab[None, :, 0], ab[None, :, 1], n)[0]
    return out.reshape((len(bounds), n) + values.shape[1:])


def leg_angles(w: Walker, rec: dict) -> np.ndarray:
    """(samples, 2, 3) joint angles (rad) of the right and left leg."""
    return rec["qpos"][:, list(w.index.leg_qpos)].reshape(-1, 2, 3)


def jsonable(x):
    """Plain-JSON version of nested metrics: numpy to Python, NaN/inf to None."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


GRF_X_MIN_PHASE = 0.02
"""A braking or propulsive phase of the stance F_x counts only if it lasts more than this fraction of stance:
shorter excursions across zero (heel-strike transients, chatter of a foot lifting off) are not phases."""
STANCE_POINTS = 101
"""Samples of % stance (0 to 100 %) the stance curves are resampled on."""
GRF_X_NAN = {"braking_peak_bw": float("nan"), "propulsion_peak_bw": float("nan"), "in_band_fraction": float("nan"),
             "sign_changes": float("nan"), "braking_then_propulsion": None}
"""``grf_x_stance`` where no stance was measured."""


def normative_stance_x(n: int = STANCE_POINTS, off_bw: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    """Winter's normative horizontal GRF over stance: (mean, sd) in BW (+ forward) on ``n`` points of % stance,
    and the normative toe-off (fraction of the cycle).

    The normative data (``reference.normative``: ``grf_x_BW_mean``, ``grf_x_BW_sd`` over
    ``pct_gait_cycle``) run from heel contact over the whole cycle. Its toe-off is taken by the walker's
    own rule -- where the mean vertical GRF (``grf_y_BW_mean``) falls below the lift-off threshold
    ``off_bw`` (BW; the walker's ``ground.contact_off_N`` / M g) after mid-stance, linearly interpolated
    -- and stance is rescaled to 0-100 %, so a walker is compared over its own stance whatever its duty
    factor (which the duty-factor bar checks on its own).
    """
    nv = reference.normative()
    pct, fy = nv["pct_gait_cycle"] / 100.0, nv["grf_y_BW_mean"]
    after = np.flatnonzero((pct >= 0.5) & (fy <= off_bw))
    if after.size == 0:
        to = float(pct[-1])
    else:
        i = int(after[0])
        # linear interpolation of the crossing between samples i - 1 and i (fy[i - 1] > off_bw >= fy[i])
        to = float(pct[i - 1] + (pct[i] - pct[i - 1]) * (fy[i - 1] - off_bw) / (fy[i - 1] - fy[i]))
    at = np.linspace(0.0, to, n)
    return np.interp(at, pct, nv["grf_x_BW_mean"]), np.interp(at, pct, nv["grf_x_BW_sd"]), to


def sign_phases(f: np.ndarray, min_phase: float = GRF_X_MIN_PHASE) -> list[int]:
    """The signs (-1, +1) of the persistent phases of a curve sampled uniformly over stance, in order.

    A run of samples of one sign is a phase only if it covers more than ``min_phase`` of the samples;
    shorter runs are dropped and the phases around them merge (so a one-sample dip across zero is not two
    sign changes). Zeros continue the sign before them (the first ones the first nonzero sign).
    """
    sg = np.sign(np.asarray(f, float))
    nz = np.flatnonzero(sg != 0)
    if nz.size == 0:
        return []
    # zeros take the sign before them (the first ones the first nonzero sign)
    sg = sg[np.maximum.accumulate(np.where(sg != 0, np.arange(sg.size), nz[0]))]
    edges = np.flatnonzero(np.diff(sg)) + 1
    starts = np.concatenate([[0], edges])
    lengths = np.diff(np.concatenate([starts, [sg.size]])).tolist()
    phases: list[int] = []
    for v, k in zip(sg[starts].tolist(), lengths):
        if k > min_phase * sg.size and (not phases or phases[-1] != v):
            phases.append(int(v))
    return phases


def horizontal_grf_stance(fx: np.ndarray, mean: np.ndarray, sd: np.ndarray,
                          min_phase: float = GRF_X_MIN_PHASE) -> dict:
    """Metrics of a stance curve of the horizontal GRF ``fx`` (BW, + forward; uniform samples from heel
    contact to toe-off) against the normative ``mean`` +- 2 ``sd`` on the same samples:

    braking_peak_bw (its minimum), propulsion_peak_bw (its maximum), in_band_fraction (fraction of the
    samples with |fx - mean| <= 2 sd), sign_changes (between the phases of :func:`sign_phases`) and
    braking_then_propulsion (exactly one braking phase followed by one propulsive one)."""
    fx = np.asarray(fx, float)
    phases = sign_phases(fx, min_phase)
    return {"braking_peak_bw": float(fx.min()), "propulsion_peak_bw": float(fx.max()),
            "in_band_fraction": float(np.mean(np.abs(fx - mean) <= 2.0 * np.asarray(sd))),
            "sign_changes": max(0, len(phases) - 1), "braking_then_propulsion": phases == [-1, 1]}


def _shifted(a: np.ndarray, fill) -> np.ndarray:
    """``a`` (cases, samples) moved one sample later along the samples: each sample sees the one before it."""
    return np.concatenate([np.full_like(a[:, :1], fill), a[:, :-1]], axis=1)


def _new_events(counts: np.ndarray, lasts: np.ndarray) -> np.ndarray:
    """(cases, samples) mask of the samples that saw a new event (:func:`event_steps` of every case: the first
    sample compares with no event). The events' steps (``lasts`` there) rise strictly along a case: a
    counter rises only with a new event, whose step is later than every earlier one's."""
    return (counts > _shifted(counts, 0)) & (lasts >= 0)


def _heel_contact_marks(rec: dict, leg: int, dt: float, min_swing_s: np.ndarray, start: np.ndarray):
    """:func:`heel_contacts` of every case at once, as marks on the samples of the (cases, samples, ...) record:
    (touchdown mask from ``start`` on, its steps, heel-contact mask, toe-off step at each heel contact).

    The latest lift-off before a touchdown at step t of sample i is the lift-off of sample i if it came before
    t, else the latest of the samples before i (whose events all came before sample i's)."""
    n_td, l_td = rec["n_touchdown"][:, :, leg], rec["last_touchdown"][:, :, leg].astype(np.int64)
    n_lo, l_lo = rec["n_liftoff"][:, :, leg], rec["last_liftoff"][:, :, leg].astype(np.int64)
    td = _new_events(n_td, l_td) & (l_td >= start[:, None])
    lo = _new_events(n_lo, l_lo)
    lo_before = np.where(lo & (l_lo < l_td), l_lo,
                         _shifted(np.maximum.accumulate(np.where(lo, l_lo, -1), axis=1), -1))
    with np.errstate(invalid="ignore"):
        hc = td & ((lo_before < 0) | ((l_td - lo_before) * dt >= min_swing_s[:, None]))
    prev_hc = _shifted(np.maximum.accumulate(np.where(hc, l_td, -1), axis=1), -1)
    to = np.where(lo_before > prev_hc, lo_before, -1)  # the last lift-off between the previous heel contact and this
    return td, l_td, hc, to


def _interp_cases(q: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """``np.interp`` of every case and channel: q (cases, m) at xp (cases, samples) of fp (cases, samples, k)
    -> (cases, m, k). (A loop of ``np.interp``: its one C pass beats any (cases, m, k) emulation in numpy.)"""
    xp = np.ascontiguousarray(xp, np.float64)  # converted once, not in every call
    out = np.empty((q.shape[0], fp.shape[2], q.shape[1]), np.float64)
    for c in range(q.shape[0]):
        fc = fp[c].T.astype(np.float64)  # (k, samples), each channel contiguous
        for k in range(fc.shape[0]):
            out[c, k] = np.interp(q[c], xp[c], fc[k])
    return np.moveaxis(out, 1, 2)


def _resample_cases(steps: np.ndarray, values: np.ndarray, a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """:func:`resample_cycles` of every case: values (cases, samples, k) onto n points of each interval [a, b]
    (cases, intervals) -> (cases, intervals, n, k)."""
    a, b = a.astype(float), b.astype(float)
    s = a[..., None] + (b - a)[..., None] * np.linspace(0.0, 1.0, n)
    out = _interp_cases(s.reshape(s.shape[0], -1), steps, values)
    return out.reshape(s.shape + values.shape[2:])


def _masked_mean(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Mean over axis 1 of (cases, intervals, ...) where ``valid`` (cases, intervals); NaN where none is."""
    v = valid.reshape(valid.shape + (1,) * (x.ndim - 2))
    cnt = valid.sum(1).reshape((-1,) + (1,) * (x.ndim - 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(v, x, 0.0).sum(1) / cnt


def _rms_rows(a: np.ndarray, b: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """RMS of a - b over axis 1 (where ``valid`` (cases, samples), if given)."""
    d2 = (a - b) ** 2
    if valid is None:
        return np.sqrt(d2.mean(1))
    v = valid.reshape(valid.shape + (1,) * (d2.ndim - 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.where(v, d2, 0.0).sum(1) / valid.sum(1).reshape((-1,) + (1,) * (d2.ndim - 2)))


def _per_case(values, key):
    """``{value: case indices}`` of ``values`` by ``key`` (cases sharing a reference or a threshold)."""
    out: dict = {}
    for c, v in enumerate(values):
        out.setdefault(key(v), []).append(c)
    return out


def _stance_metrics(cfgs, w: Walker, rec: dict, A, B, valid, TO, from_hc, tds, ltds, sel, pct, a0, b1, f_bw,
                    cyc_grf) -> list[dict]:
    """The free walkers' metrics over their steady cycles [A, B) (cases, cycles; where ``valid``): duty factor,
    speed, stride, touchdowns per stride, the right foot's mean-cycle GRF peaks and its RMS against Winter's
    trial, and its mean stance F_x against Winter's normative band (``grf_x_stance``,
    :func:`horizontal_grf_stance`). ``tds``, ``ltds``: touchdowns per stride of each foot; ``TO``: each cycle's toe-off (> 0 where there is one), ``from_hc``: the
    cases whose cycles are heel-contact cycles (others have no duty factor or stance); ``f_bw``: the right
    foot's (F_x, F_z) in body weights (:func:`_grf_bw`), ``cyc_grf`` their mean cycle (cases, 101, 2)."""
    dt = w.dt
    C = len(cfgs)
    nan = float("nan")
    steps = rec["step"]
    n_c = valid.sum(1)
    bw = _body_weights(cfgs)
    has_to = valid & from_hc[:, None] & (TO > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        duty_c = (TO - A) / (B - A)
        duty = np.where(has_to.any(1), np.where(has_to, duty_c, 0.0).sum(1) / has_to.sum(1), nan)
    x = rec["qpos"][:, :, w.index.root_qpos[0]]
    xab = _interp_cases(np.stack([a0, b1], 1).astype(float), steps, x[..., None])[..., 0]
    speed = (xab[:, 1] - xab[:, 0]) / ((b1 - a0) * dt)
    stride = (xab[:, 1] - xab[:, 0]) / np.maximum(n_c, 1)

    fx, fz = cyc_grf[..., 0], cyc_grf[..., 1]
    d = np.where(np.isfinite(duty), duty, reference.winter_duty_factor())
    half = np.maximum(1, np.rint(50 * d)).astype(int)
    end = np.maximum(half + 1, np.rint(100 * d)).astype(int)
    k = np.arange(101)
    first = np.where(k < half[:, None], fz, -np.inf).max(1)
    second = np.where((k >= half[:, None]) & (k < end[:, None]), fz, -np.inf).max(1)
    fz_max = np.where(sel, f_bw[..., 1], -np.inf).max(1)
    wc = reference.winter_cycle()
    meas_fz = np.interp(pct * 100, wc["pct_gait_cycle"], wc["grf_vertical_BW"])
    meas_fx = np.interp(pct * 100, wc["pct_gait_cycle"], wc["grf_horizontal_BW"])
    rms_fz, rms_fx = _rms_rows(fz, meas_fz[None]), _rms_rows(fx, meas_fx[None])
    # Horizontal GRF over stance: each cycle from its heel contact to its toe-off, on % stance.
    stance = has_to & (A < TO) & (TO < B)
    fx_st = _masked_mean(_resample_cases(steps, f_bw[..., :1], A, np.where(stance, TO, B), STANCE_POINTS)[..., 0],
                         stance)
    norms = {off: normative_stance_x(STANCE_POINTS, off)
             for off in {cfgs[c].ground.contact_off_N / bw[c] for c in range(C)}}
    out = []
    for c in range(C):
        m = {"duty_factor": float(duty[c]), "speed_m_s": float(speed[c]), "stride_m": float(stride[c]),
             "touchdowns_per_stride": float(tds[c]), "left_touchdowns_per_stride": float(ltds[c]),
             "grf_peaks_bw": {"first": float(first[c]), "second": float(second[c]), "max": float(fz_max[c])},
             "grf_x_peak_bw": float(np.abs(fx[c]).max()),
             "grf_rms_bw": {"vertical": float(rms_fz[c]), "horizontal": float(rms_fx[c])}}
        if stance[c].any():
            mean, sd, _ = norms[cfgs[c].ground.contact_off_N / bw[c]]
            m["grf_x_stance"] = horizontal_grf_stance(fx_st[c], mean, sd)
        else:
            m["grf_x_stance"] = dict(GRF_X_NAN)
        out.append(m)
    return out


def _body_weights(cfgs) -> np.ndarray:
    return np.array([c.body.mass_kg * c.body.gravity_m_s2 for c in cfgs])


def _grf_bw(rec: dict, bw: np.ndarray) -> np.ndarray:
    """The right foot's (F_x, F_z) in body weights (cases, samples, 2), in the record's own precision (as a
    record divided by a Python float is)."""
    grf = rec["grf"][:, :, 0, :]
    return grf / (bw.astype(grf.dtype) if grf.dtype.kind == "f" else bw)[:, None, None]


def _nan_stance() -> dict:
    """The stance metrics where there are none (a fixed trunk, or no complete cycle)."""
    nan = float("nan")
    return dict(duty_factor=nan, speed_m_s=nan, stride_m=nan, touchdowns_per_stride=nan,
                grf_peaks_bw={"first": nan, "second": nan, "max": nan}, grf_x_peak_bw=nan,
                grf_rms_bw={"vertical": nan, "horizontal": nan}, grf_x_stance=dict(GRF_X_NAN))


def _nan_metrics() -> dict:
    """The steady-gait metrics of a run without a complete cycle."""
    nan = float("nan")
    joints = ("hip", "knee", "ankle")
    return dict(cycle_s=nan, cycle_change_pct=nan, steady_window_s=None, rms_deg=dict.fromkeys(joints, nan),
                tracking_rms_deg=dict.fromkeys(joints, nan), **_nan_stance())


def gait_metrics(cfg: WalkerConfig, w: Walker, rec: dict, reset: str, start_step: int = 0,
                 tracking: bool = True) -> dict:
    """All metrics of ``metrics.json`` for one recorded run (see module docstring); steps are absolute.

    Events before ``start_step`` (e.g. while settling before a reset mode was switched on) are ignored.
    ``tracking``: also the tracking RMS (the angles against the controller's own desired angles; the
    costliest metric, which no objective uses). One case of :func:`gait_metrics_batch`.
    """
    return gait_metrics_batch([cfg], w, {k: np.asarray(v)[None] for k, v in rec.items()}, [reset], [start_step],
                              tracking)[0]


def gait_metrics_batch(cfgs: list[WalkerConfig], w: Walker, rec: dict, resets: list[str], start_steps,
                       tracking: bool = True) -> list[dict]:
    """:func:`gait_metrics` of many recorded runs at once: ``rec`` holds every case's record (cases first, then
    samples; one sampling for all), ``cfgs``, ``resets`` and ``start_steps`` one per case. The cases'
    events, cycles and curves are computed together on (cases, ...) arrays: a calibration's population is
    measured in one pass, not case by case."""
    C = len(cfgs)
    if not (len(resets) == C and len(start_steps) == C and np.shape(rec["step"])[0] == C):
        raise ValueError(f"gait_metrics_batch: {C} configs, {len(resets)} resets, {len(start_steps)} start steps and "
                         f"{np.shape(rec['step'])[0]} records: one of each per case")
    if C == 0:
        return []
    rec = {k: np.asarray(v) for k, v in rec.items()}
    # A case that ended before its record began is frozen (the step keeps an ended case's whole state, its step
    # too): its record is its first sample repeated, and is measured on that sample alone. A calibration records
    # its whole population over the last seconds and most candidates fell long before: their samples cost the
    # batch's event marks most of their time, for metrics that are those of one sample.
    before = rec["outcome"][:, 0] != Outcome.WALKING
    if before.any() and rec["step"].shape[1] > 1:
        out: list = [None] * C
        for sel, cut in ((np.flatnonzero(before), slice(0, 1)), (np.flatnonzero(~before), slice(None))):
            if sel.size:
                ms = _gait_metrics_cases([cfgs[c] for c in sel], w, {k: v[sel, cut] for k, v in rec.items()},
                                         [resets[c] for c in sel], np.asarray(start_steps)[sel], tracking)
                for c, m in zip(sel, ms):
                    out[c] = m
        return out
    return _gait_metrics_cases(cfgs, w, rec, resets, start_steps, tracking)


def _gait_metrics_cases(cfgs: list[WalkerConfig], w: Walker, rec: dict, resets: list[str], start_steps,
                        tracking: bool) -> list[dict]:
    """:func:`gait_metrics_batch` of checked records, every sample of every case measured."""
    C = len(cfgs)
    dt = w.dt
    steps = rec["step"]
    start = np.asarray(start_steps, np.int64)
    ms = np.array([c.ground.min_swing_s for c in cfgs])
    td, td_step, hc, to_at = _heel_contact_marks(rec, 0, dt, ms, start)
    ltd, ltd_step, lhc, lto_at = _heel_contact_marks(rec, 1, dt, ms, start)
    ph = rec["phi"][:, :, 0]
    # phase wraps (2 pi to 0) of the right oscillator: the cycles where there are no heel contacts
    wrap = np.concatenate([np.zeros_like(ph[:, :1], bool), np.diff(ph, axis=1) < -np.pi], 1)
    wrap &= steps >= start[:, None]
    K = max(c.walk.steady_cycles for c in cfgs)
    A = np.zeros((C, K), np.int64)
    B = np.ones((C, K), np.int64)
    TO = np.full((C, K), -1, np.int64)
    valid = np.zeros((C, K), bool)
    from_hc = np.zeros(C, bool)
    per_stride = np.full((C, 2), np.nan)  # touchdowns inside each cycle [a, b), averaged over the cycles
    ms_out = []
    for c in range(C):
        outcome = int(rec["outcome"][c, -1])
        m: dict = {"reset": resets[c], "fixed_trunk": w.fixed_trunk, "outcome": Outcome(outcome).name.lower(),
                   "fell": outcome == Outcome.FELL, "unstable": outcome == Outcome.UNSTABLE,
                   "stalled": outcome == Outcome.STALLED, "seconds": float(steps[c, -1] * dt),
                   "ankle_gains_mgh": muscles.ankle_gains(cfgs[c])}
        ih, il = np.flatnonzero(hc[c]), np.flatnonzero(lhc[c])
        hcs = td_step[c, ih]
        tos = to_at[c, ih[1:]]
        m["events"] = {"right_hc_steps": hcs, "right_to_steps": tos,
                       "left_hc_steps": ltd_step[c, il], "left_to_steps": lto_at[c, il[1:]]}
        if w.fixed_trunk or hcs.size < 2:
            bounds_all = steps[c, wrap[c]].astype(np.int64)
            m["cycle_source"] = "oscillator phase"
        else:
            bounds_all = hcs
            m["cycle_source"] = "heel contact"
            from_hc[c] = True
        k = cfgs[c].walk.steady_cycles
        n = max(0, min(k, bounds_all.size - 1))
        m["n_cycles"] = n
        if n:
            A[c, :n], B[c, :n] = bounds_all[-n - 1:-1], bounds_all[-n:]
            valid[c, :n] = True
            if from_hc[c]:
                TO[c, :n] = tos[-n:]
            for leg, (mask, st) in enumerate(((td, td_step), (ltd, ltd_step))):
                ev = st[c, mask[c]]
                per_stride[c, leg] = np.mean(np.searchsorted(ev, B[c, :n]) - np.searchsorted(ev, A[c, :n]))
        else:
            m.update(_nan_metrics())
        ms_out.append(m)
    live = np.flatnonzero(valid.any(1))
    if live.size == 0:
        return ms_out
    # the cases with cycles only, from here on
    sub = (lambda a: a) if live.size == C else (lambda a: a[live])
    r = {k: sub(v) for k, v in rec.items() if k in ("step", "qpos", "phi", "grf")}
    cf = [cfgs[c] for c in live]
    A, B, TO, valid, from_hc = sub(A), sub(B), sub(TO), sub(valid), sub(from_hc)
    steps = r["step"]
    n_c = valid.sum(1)
    a0 = A[:, 0]
    b1 = np.take_along_axis(B, (n_c - 1)[:, None], 1)[:, 0]
    T = np.where(valid, (B - A) * dt, 0.0)
    T_mean = T.sum(1) / n_c
    T_sd = np.sqrt(np.where(valid, (T - T_mean[:, None]) ** 2, 0.0).sum(1) / n_c)
    dT = np.where(valid[:, 1:], np.abs(np.diff(T, axis=1)), 0.0).max(1) if K > 1 else np.zeros(live.size)
    change = np.where(n_c > 1, 100 * dT / T_mean, float("nan"))
    angles = np.take(r["qpos"], list(w.index.leg_qpos), axis=2).reshape(live.size, -1, 2, 3)
    # the mean cycle of the right leg's angles and (free walker) its foot's F_x, F_z: one resampling
    f_bw = None if w.fixed_trunk else _grf_bw(r, _body_weights(cf))
    chans = [angles[:, :, 0]] + ([] if f_bw is None else [f_bw])
    cyc = _masked_mean(_resample_cases(steps, np.concatenate(chans, -1), A, B, 101), valid)
    mean_cycle = cyc[..., :3]  # (cases, 101, 3)
    pct = np.linspace(0, 1, 101)
    rms = np.empty((live.size, 3))
    for src, idx in _per_case(cf, lambda c: c.reference.hip_source).items():
        phase_meas, ang_meas = reference.winter_stride(src)
        meas = np.stack([np.interp(pct, phase_meas / (2 * np.pi), ang_meas[:, j]) for j in range(3)], -1)
        rms[idx] = np.rad2deg(_rms_rows(mean_cycle[idx], meas[None]))
    sel = (steps >= a0[:, None]) & (steps <= b1[:, None])
    trk = np.full((live.size, 3), np.nan)
    if tracking:  # eq. 5's reference at the steady window's samples, per group of one Fourier fit
        for (src, nh), idx in _per_case(cf, lambda c: (c.reference.hip_source, c.reference.n_harmonics)).items():
            rcs = [reference.reference_curves(cf[i].reference) for i in idx]
            col = lambda f: np.stack([getattr(x, f) for x in rcs])[:, None, None, :]  # (cases, 1, 1, 3)
            th_star, _ = reference.desired_angles(rcs[0].coef, col("offset"), col("scale"), col("shift_rad"),
                                                  r["phi"][idx][:, :, :1])
            trk[idx] = np.rad2deg(_rms_rows(angles[idx][:, :, 0], th_star[:, :, 0], sel[idx]))
    st = None if w.fixed_trunk else _stance_metrics(cf, w, r, A, B, valid, TO, from_hc,
                                                      *sub(per_stride).T, sel, pct, a0, b1, f_bw,
                                                      cyc[..., 3:])
    joints = ("hip", "knee", "ankle")
    T_mean, T_sd, change, rms, trk = (x.tolist() for x in (T_mean, T_sd, change, rms, trk))
    for i, c in enumerate(live.tolist()):
        m = ms_out[c]
        m["cycle_s"], m["cycle_sd_s"], m["cycle_change_pct"] = T_mean[i], T_sd[i], change[i]
        m["steady_window_s"] = [float(a0[i] * dt), float(b1[i] * dt)]
        m["rms_deg"] = dict(zip(joints, rms[i]))
        m["tracking_rms_deg"] = dict(zip(joints, trk[i]))
        m.update(_nan_stance() if st is None else st[i])
    return ms_out


def event_times(m: dict, dt: float) -> dict[str, np.ndarray]:
    """Event times (s) for the trajectory file, from ``gait_metrics``'s ``events``."""
    ev = m["events"]
    return {k.replace("_steps", "_t"): np.asarray(v, float) * dt
            for k, v in ev.items()}
