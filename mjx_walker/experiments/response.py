"""Responses to single pushes (paper Fig. 6): a pushed walker beside the unpushed one.

``run`` computes the mode's steady state (as a sweep does), then walks two or more cases from it in
one batched rollout: the unpushed walker and each pushed one (magnitude N at ``timing`` % of the
mode's steady cycle after a right heel contact, ``duration`` s). It writes

- ``response.npz``: every case's trajectory (``t`` s from the steady heel contact, stick points,
  HAT speed and pitch, foot contact) and its right heel contact times;
- ``response.json``: per pushed case the outcome, the right heel contact times (pushed and unpushed),
  the shift of each contact after the push against the unpushed gait (s; + later), the HAT speed and
  pitch extremes in the 3 s after the push onset, and how the paper describes its own Fig. 6;
- ``fig6.png`` (:func:`redraw`, from ``response.npz`` and ``response.json`` alone).

With no magnitude given it runs the paper's two examples: -140 N and +60 N at 30 % with both resets.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from mjx_walker.analysis import gait as analysis
from mjx_walker.config import walker_config as config_mod
from mjx_walker import engine
from mjx_walker.config import outputs
from mjx_walker.engine import progress
from mjx_walker.engine import steady as steady_mod
from mjx_walker.model import walker
from mjx_walker.analysis.gait import jsonable
from mjx_walker.config.walker_config import ConfigError, steps_of
from mjx_walker.model.state import OUTCOME_NAMES, Outcome

PAPER_EXAMPLES = ((-140.0, 30.0), (60.0, 30.0))
"""Fig. 6 B and C: (N, % of the cycle) with resets at foot contact and foot-off."""
RECORD_S = 0.01


def _hc_times(rec: dict, dt: float, min_swing_s: float) -> np.ndarray:
    td, lo = analysis.events(rec, 0)
    hc, _ = analysis.heel_contacts(td, lo, dt, min_swing_s)
    return hc * dt


def _cases(cfg, rec: dict, res, traj: dict, examples, onsets, start: int, T: float, duration: float, n_runs: int):
    """Per pushed case: its right heel contacts beside the unpushed walker's (and their shifts), the
    HAT's speed and pitch extremes in the 3 s after the onset, the outcome. Returns every run's heel
    contact times (s after the steady heel contact; the unpushed walker first) and the cases."""
    dt = cfg.sim.dt_s
    t = traj["t"]
    min_swing = cfg.ground.min_swing_s
    hcs = [_hc_times({k: v[i] for k, v in rec.items()}, dt, min_swing) - start * dt for i in range(n_runs)]
    unp = hcs[0]
    cases = []
    for i, ((f, pct), on) in enumerate(zip(examples, onsets), start=1):
        t_on = on * dt
        after_p = hcs[i][hcs[i] > t_on]
        after_u = unp[unp > t_on]
        n = min(len(after_p), len(after_u))
        shift = (after_p[:n] - after_u[:n]).tolist()
        win = (t >= t_on) & (t <= t_on + 3.0)
        code = int(res.state.outcome[i])
        cases.append({
            "magnitude_N": f, "timing_pct": pct, "onset_s": t_on, "duration_s": duration, "cycle_s": T,
            "outcome": OUTCOME_NAMES[Outcome(code)], "outcome_time_s": (float((int(res.state.outcome_step[i]) - start)
                                                                              * dt - t_on) if code else None),
            "contact_times_s": hcs[i].tolist(), "unpushed_contact_times_s": unp.tolist(),
            "contact_shift_s": shift,
            "hat_speed_m_s": {"min": float(traj["hat_vx"][i][win].min()), "max": float(traj["hat_vx"][i][win].max()),
                              "unpushed_mean": float(traj["hat_vx"][0][win].mean())},
            "hat_pitch_rad": {"min": float(traj["pitch"][i][win].min()), "max": float(traj["pitch"][i][win].max()),
                              "unpushed_min": float(traj["pitch"][0][win].min()),
                              "unpushed_max": float(traj["pitch"][0][win].max())},
        })
    return hcs, cases


def run(config: str | None, out_dir, reset: str = "both", magnitude: float | None = None,
        timing: float | None = None, duration: float = 0.1, seconds: float = 10.0, overrides=None,
        progress_bar: bool = True, steady_spec: steady_mod.SteadySpec | None = None) -> dict:
    """Run the responses (see module docstring); returns the ``response.json`` content."""
    examples = PAPER_EXAMPLES if magnitude is None else ((float(magnitude), 30.0 if timing is None else float(timing)),)
    if magnitude is None and timing is not None:
        raise ConfigError("--timing without --magnitude: give both, or neither for the paper's two examples")
    path = config_mod.resolve_config(config or "default", Path.cwd())
    cfg = config_mod.load_config(path, overrides or {})
    dt = cfg.sim.dt_s
    steps_of("--duration", duration, dt, allow_zero=False)
    out = outputs.prepare_dir(out_dir)
    w = walker.make_walker(cfg)
    spec = steady_spec or steady_mod.SteadySpec()
    bar = progress.Bar("steady", enabled=progress_bar)
    st = steady_mod.run(w, [cfg], (reset,), spec, progress=bar)
    bar.close()
    if not st.walking[0]:
        raise ConfigError(f"the walker does not walk steadily with reset = {reset} (it fell before the steady "
                          "state); no response to draw")
    T = float(st.cycle_s[0])
    snap = steady_mod.take(st, np.zeros(len(examples) + 1, int))
    start = int(np.asarray(st.state.step)[0])
    base = walker.params_from_config(cfg, reset=reset, xp=np)
    onsets = [int(round(pct / 100.0 * T / dt)) for _, pct in examples]
    horizon = steps_of("--seconds", seconds, dt, allow_zero=False)
    total = max(onsets) + horizon
    every = steps_of("record interval", RECORD_S, dt)
    total = int(np.ceil(total / every) * every)
    plist = [base.replace(stop_step=np.int32(start + total))]  # the unpushed walker first
    for (f, _), on in zip(examples, onsets):
        plist.append(base.replace(push_force=np.asarray(f, base.push_force.dtype), push_start=np.int32(start + on),
                                  push_steps=np.int32(steps_of("--duration", duration, dt)),
                                  stop_step=np.int32(start + total)))
    p = engine.batch(plist)
    bar = progress.Bar("response", enabled=progress_bar)
    res = engine.rollout(w, p, snap, total, recorder=engine.Recorder(every, engine.full_sample),
                         progress=bar, stop_when_done=False)
    bar.close()
    rec = res.records
    t = (np.arange(rec["step"].shape[1]) + 1) * every * dt  # s from the steady heel contact (sample k: k+1 intervals)
    x = rec["qpos"][..., w.index.root_qpos[0]]
    traj = {"t": t, "points": rec["points"][..., [0, 2]], "hat_vx": np.gradient(x, axis=1) / (every * dt),
            "pitch": rec["qpos"][..., w.index.root_qpos[2]], "in_contact": rec["in_contact"],
            "outcome": rec["outcome"]}
    hcs, cases = _cases(cfg, rec, res, traj, examples, onsets, start, T, duration, len(plist))
    doc = {"config": str(path), "reset": reset, "device": str(jax.devices()[0]), "dtype": str(np.dtype(walker.native_dtype())),
           "steady": {"cycle_s": T, "change_pct": float(st.change_pct[0]), "settle_s": spec.settle_s,
                      "after_switch_s": spec.after_switch_s},
           "paper": "Fig. 6 (both resets): -140 N at 30 % slows the HAT, which tilts backward; the next contact "
                    "is delayed and walking recovers. +60 N at 30 % speeds it up, it tilts forward; the next contact "
                    "advances, the one after is delayed, and walking recovers.",
           "cases": cases}
    np.savez_compressed(out / "response.npz", t=t, points=traj["points"], hat_vx=traj["hat_vx"], pitch=traj["pitch"],
                        in_contact=traj["in_contact"], outcome=traj["outcome"],
                        hc_times=np.array([np.pad(h, (0, 64 - len(h)), constant_values=np.nan)[:64] for h in hcs]),
                        magnitudes=np.array([0.0] + [c["magnitude_N"] for c in cases]),
                        onsets=np.array([np.nan] + [c["onset_s"] for c in cases]), duration=np.asarray(duration))
    (out / "response.json").write_text(json.dumps(jsonable(doc), indent=2) + "\n")
    redraw(out)
    return doc


def redraw(out_dir) -> None:
    """``fig6.png`` from ``response.npz`` / ``response.json`` (no simulation)."""
    from mjx_walker.io import plots

    out = Path(out_dir)
    try:
        z = dict(np.load(out / "response.npz"))
        doc = json.loads((out / "response.json").read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{out}: cannot read response.npz / response.json ({exc})") from None
    plots.fig6(z, doc, out / "fig6.png")
