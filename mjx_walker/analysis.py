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
- joint-angle RMS: the right leg's mean cycle (resampled on 101 points of % cycle) against the
  measured curve at the same % cycle (``reference.winter_stride``), degrees. Tracking RMS: the
  instantaneous angles against the controller's own desired angles theta*(phi(t)).
"""

from __future__ import annotations

import math

import numpy as np

from . import muscles, reference
from .config import WalkerConfig
from .state import Outcome
from .walker import Walker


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
    out = []
    for a, b in bounds:
        s = a + (b - a) * np.linspace(0.0, 1.0, n)
        out.append(np.stack([np.interp(s, steps, flat[:, k]) for k in range(flat.shape[1])], -1))
    return np.asarray(out).reshape((len(bounds), n) + values.shape[1:])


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


def gait_metrics(cfg: WalkerConfig, w: Walker, rec: dict, reset: str, start_step: int = 0) -> dict:
    """All metrics of ``metrics.json`` for one recorded run (see module docstring); steps are absolute.

    Events before ``start_step`` (e.g. while settling before a reset mode was switched on) are ignored.
    """
    dt = w.dt
    bw = cfg.body.mass_kg * cfg.body.gravity_m_s2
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
    rc = reference.reference_curves(cfg.reference)
    th_star, _ = reference.desired_angles(rc.coef, rc.offset, rc.scale, rc.shift_rad, rec["phi"])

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
                 grf_x_peak_bw=nan, grf_rms_bw={"vertical": nan, "horizontal": nan})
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
    m["tracking_rms_deg"] = {j: float(np.rad2deg(_rms(angles[sel, 0, i], th_star[sel, 0, i])))
                             for i, j in enumerate(("hip", "knee", "ankle"))}
    if w.fixed_trunk:
        m.update(duty_factor=nan, speed_m_s=nan, stride_m=nan, touchdowns_per_stride=nan,
                 grf_peaks_bw={"first": nan, "second": nan, "max": nan}, grf_x_peak_bw=nan,
                 grf_rms_bw={"vertical": nan, "horizontal": nan})
        return m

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
    return m


def event_times(m: dict, dt: float) -> dict[str, np.ndarray]:
    """Event times (s) for the trajectory file, from ``gait_metrics``'s ``events``."""
    ev = m["events"]
    return {k.replace("_steps", "_t"): np.asarray(v, float) * dt
            for k, v in ev.items()}
