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
    """Resample ``values`` (samples, ...) onto n points of each cycle [a, b] (steps). -> (cycles, n, ...)."""
    steps = rec["step"].astype(float)
    flat = values.reshape(values.shape[0], -1)
    ab = np.asarray(bounds, float).reshape(-1, 2)
    s = (ab[:, :1] + (ab[:, 1:] - ab[:, :1]) * np.linspace(0.0, 1.0, n)).ravel()  # every cycle's points at once
    out = np.stack([np.interp(s, steps, flat[:, k]) for k in range(flat.shape[1])], -1)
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


def _rms(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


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
    sg[:nz[0]] = sg[nz[0]]
    for i in range(nz[0] + 1, sg.size):  # fill zeros forward
        if sg[i] == 0:
            sg[i] = sg[i - 1]
    edges = np.flatnonzero(np.diff(sg)) + 1
    starts = np.concatenate([[0], edges])
    lengths = np.diff(np.concatenate([starts, [sg.size]]))
    phases: list[int] = []
    for a, k in zip(starts, lengths):
        if k > min_phase * sg.size and (not phases or phases[-1] != sg[a]):
            phases.append(int(sg[a]))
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


def _stance_metrics(cfg: WalkerConfig, w: Walker, rec: dict, bounds: list, hc, to, td, ltd, sel, pct) -> dict:
    """The free walker's metrics over the steady cycles ``bounds``: duty factor, speed, stride,
    touchdowns per stride, the right foot's mean-cycle GRF peaks and its RMS against Winter's trial, and
    its mean stance F_x against Winter's normative band (``grf_x_stance``, :func:`horizontal_grf_stance`)."""
    dt = w.dt
    bw = cfg.body.mass_kg * cfg.body.gravity_m_s2
    a0, b1 = bounds[0][0], bounds[-1][1]
    nan = float("nan")
    m: dict = {}
    duty = [(t - a) / (b - a) for (a, b), t in zip(bounds, to[-len(bounds):]) if t > 0] if hc.size >= 2 else []
    m["duty_factor"] = float(np.mean(duty)) if duty else nan
    x = rec["qpos"][:, w.index.root_qpos[0]]
    steps = rec["step"].astype(float)
    xa, xb = np.interp([a0, b1], steps, x)
    m["speed_m_s"] = float((xb - xa) / ((b1 - a0) * dt))
    m["stride_m"] = float((xb - xa) / len(bounds))
    m["touchdowns_per_stride"] = float(np.mean([np.sum((td >= a) & (td < b)) for a, b in bounds]))
    m["left_touchdowns_per_stride"] = float(np.mean([np.sum((ltd >= a) & (ltd < b)) for a, b in bounds]))
    fz = resample_cycles(rec, rec["grf"][:, 0, 1] / bw, bounds).mean(0)
    d = m["duty_factor"] if np.isfinite(m["duty_factor"]) else reference.winter_duty_factor()
    half = max(1, int(round(50 * d)))
    end = max(half + 1, int(round(100 * d)))
    m["grf_peaks_bw"] = {"first": float(fz[:half].max()), "second": float(fz[half:end].max()),
                         "max": float((rec["grf"][sel, 0, 1] / bw).max())}
    fx = resample_cycles(rec, rec["grf"][:, 0, 0] / bw, bounds).mean(0)
    m["grf_x_peak_bw"] = float(np.abs(fx).max())
    wc = reference.winter_cycle()
    meas_fz = np.interp(pct * 100, wc["pct_gait_cycle"], wc["grf_vertical_BW"])
    meas_fx = np.interp(pct * 100, wc["pct_gait_cycle"], wc["grf_horizontal_BW"])
    m["grf_rms_bw"] = {"vertical": _rms(fz, meas_fz), "horizontal": _rms(fx, meas_fx)}
    # Horizontal GRF over stance: each cycle from its heel contact to its toe-off, on % stance.
    stances = [(a, t) for (a, b), t in zip(bounds, to[-len(bounds):]) if a < t < b] if hc.size >= 2 else []
    if stances:
        fx_st = resample_cycles(rec, rec["grf"][:, 0, 0] / bw, stances, STANCE_POINTS).mean(0)
        mean, sd, _ = normative_stance_x(STANCE_POINTS, cfg.ground.contact_off_N / bw)
        m["grf_x_stance"] = horizontal_grf_stance(fx_st, mean, sd)
    else:
        m["grf_x_stance"] = dict(GRF_X_NAN)
    return m


def gait_metrics(cfg: WalkerConfig, w: Walker, rec: dict, reset: str, start_step: int = 0) -> dict:
    """All metrics of ``metrics.json`` for one recorded run (see module docstring); steps are absolute.

    Events before ``start_step`` (e.g. while settling before a reset mode was switched on) are ignored.
    """
    dt = w.dt
    outcome = int(rec["outcome"][-1])
    done_steps = rec["step"][-1]
    m: dict = {
        "reset": reset,
        "fixed_trunk": w.fixed_trunk,
        "outcome": Outcome(outcome).name.lower(),
        "fell": outcome == Outcome.FELL,
        "unstable": outcome == Outcome.UNSTABLE,
        "stalled": outcome == Outcome.STALLED,
        "seconds": float(done_steps * dt),
        "ankle_gains_mgh": muscles.ankle_gains(cfg),
    }
    angles = leg_angles(w, rec)
    phase_meas, ang_meas = reference.winter_stride(cfg.reference.hip_source)
    pct_meas = phase_meas / (2 * np.pi)

    keep = lambda a: a[a >= start_step]
    # Touchdowns count from start_step; earlier lift-offs still tell how long the foot was in the air.
    td, lo = events(rec, 0)
    td = keep(td)
    ms = cfg.ground.min_swing_s
    hc, to = heel_contacts(td, lo, dt, ms)
    ltd, llo = events(rec, 1)
    ltd = keep(ltd)
    lhc, lto = heel_contacts(ltd, llo, dt, ms)
    m["events"] = {"right_hc_steps": hc, "right_to_steps": to, "left_hc_steps": lhc, "left_to_steps": lto}
    if w.fixed_trunk or hc.size < 2:
        bounds_all = keep(phase_wraps(rec, 0))
        m["cycle_source"] = "oscillator phase" if (w.fixed_trunk or hc.size < 2) else "heel contact"
    else:
        bounds_all = hc
        m["cycle_source"] = "heel contact"
    k = cfg.walk.steady_cycles
    bounds = list(zip(bounds_all[:-1], bounds_all[1:]))[-k:]
    m["n_cycles"] = len(bounds)
    nan = float("nan")
    if not bounds:
        m.update(cycle_s=nan, cycle_change_pct=nan, duty_factor=nan, speed_m_s=nan, stride_m=nan,
                 steady_window_s=None, rms_deg={j: nan for j in ("hip", "knee", "ankle")},
                 tracking_rms_deg={j: nan for j in ("hip", "knee", "ankle")},
                 grf_peaks_bw={"first": nan, "second": nan, "max": nan}, touchdowns_per_stride=nan,
                 grf_x_peak_bw=nan, grf_rms_bw={"vertical": nan, "horizontal": nan}, grf_x_stance=dict(GRF_X_NAN))
        return m
    a0, b1 = bounds[0][0], bounds[-1][1]
    T = np.array([(b - a) * dt for a, b in bounds])
    m["cycle_s"] = float(T.mean())
    m["cycle_sd_s"] = float(T.std())
    m["cycle_change_pct"] = float(100 * np.max(np.abs(np.diff(T))) / T.mean()) if T.size > 1 else nan
    m["steady_window_s"] = [float(a0 * dt), float(b1 * dt)]

    cyc = resample_cycles(rec, angles[:, 0], bounds)  # (c, 101, 3)
    mean_cycle = cyc.mean(0)
    pct = np.linspace(0, 1, 101)
    meas = np.stack([np.interp(pct, pct_meas, ang_meas[:, j]) for j in range(3)], -1)
    m["rms_deg"] = {j: float(np.rad2deg(_rms(mean_cycle[:, i], meas[:, i]))) for i, j in enumerate(("hip", "knee", "ankle"))}
    sel = (rec["step"] >= a0) & (rec["step"] <= b1)
    rc = reference.reference_curves(cfg.reference)  # eq. 5's reference, on the steady window's samples only
    th_star, _ = reference.desired_angles(rc.coef, rc.offset, rc.scale, rc.shift_rad, rec["phi"][sel, :1])
    m["tracking_rms_deg"] = {j: float(np.rad2deg(_rms(angles[sel, 0, i], th_star[:, 0, i])))
                             for i, j in enumerate(("hip", "knee", "ankle"))}
    if w.fixed_trunk:
        m.update(duty_factor=nan, speed_m_s=nan, stride_m=nan, touchdowns_per_stride=nan,
                 grf_peaks_bw={"first": nan, "second": nan, "max": nan}, grf_x_peak_bw=nan,
                 grf_rms_bw={"vertical": nan, "horizontal": nan}, grf_x_stance=dict(GRF_X_NAN))
        return m

    m.update(_stance_metrics(cfg, w, rec, bounds, hc, to, td, ltd, sel, pct))
    return m


def event_times(m: dict, dt: float) -> dict[str, np.ndarray]:
    """Event times (s) for the trajectory file, from ``gait_metrics``'s ``events``."""
    ev = m["events"]
    return {k.replace("_steps", "_t"): np.asarray(v, float) * dt
            for k, v in ev.items()}
