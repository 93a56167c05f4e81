"""The ``walk`` experiment: one walker, one reset mode, its metrics, trajectory and figures.

Protocol (as the paper, Sec. 4.2): the walker starts from the config's initial state and walks
without phase reset; for a reset mode other than ``none`` it first settles for ``walk.settle_s``,
then the mode is switched on (phi_hat = phi at that instant) and the requested ``seconds`` are
counted from there. A ``[push]`` in the config (``--set push.force_N=-100 --set push.onset_s=12``)
acts at its onset, counted from the start of the run. Outputs in the run directory:

- ``metrics.json``: :func:`mjx_walker.analysis.gait_metrics` of the counted part;
- ``trajectory.npz``: the whole recorded time series (settling included, ``t`` in s);
- ``steady_state.npz``: the state at the last right heel contact (restartable: :func:`load_state`);
- ``fig3_stick.png``, ``fig4_comparison.png`` (``plots``), drawn from the files above;
- ``config.toml``: the resolved config of the run.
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
from mjx_walker.model import state as state_mod
from mjx_walker.model import walker
from mjx_walker.analysis.gait import jsonable
from mjx_walker.config.walker_config import ConfigError, WalkerConfig, steps_of
from mjx_walker.model.state import Outcome


def trajectory_arrays(cfg: WalkerConfig, w: walker.Walker, rec: dict, m: dict, reset: str) -> dict[str, np.ndarray]:
    """The arrays of ``trajectory.npz`` (see README) from one case's records and its metrics."""
    pts = rec["points"]
    names = walker.POINTS
    P = lambda n: pts[:, names.index(n)][:, [0, 2]]
    leg = lambda n: np.stack([P(n + "_r"), P(n + "_l")], 1)
    out = {
        "t": rec["step"] * w.dt, "dt": np.asarray(w.dt), "reset": np.asarray(reset),
        "body_weight_N": np.asarray(cfg.body.mass_kg * cfg.body.gravity_m_s2),
        "joint_angles": analysis.leg_angles(w, rec), "qpos": rec["qpos"], "qvel": rec["qvel"],
        "grf": rec["grf"], "act": rec["act"], "phi": rec["phi"], "phi_hat": rec["phi_hat"],
        "in_contact": rec["in_contact"], "outcome": rec["outcome"],
        "hat_top": P("hat_top"), "hip": P("hip"), "knee": leg("knee"), "ankle": leg("ankle"),
        "heel": leg("heel"), "toe": leg("toe"),
    }
    out.update(analysis.event_times(m, w.dt))
    return out


def check_duration(cfg: WalkerConfig, seconds: float, settle: float, what: str = "--seconds") -> None:
    """The run must be a whole number of record intervals (nothing is rounded up silently)."""
    ri = cfg.sim.record_interval_s
    n = steps_of("sim.record_interval_s", ri, cfg.sim.dt_s)
    for name, v in ((what, seconds), ("walk.settle_s", settle)):
        k = steps_of(name, v, cfg.sim.dt_s)
        if k % n:
            raise ConfigError(f"{name} = {v} s: must be a whole number of record intervals "
                              f"(sim.record_interval_s = {ri} s)")
    if seconds < ri:
        raise ConfigError(f"{what} = {seconds} s: shorter than one record interval (sim.record_interval_s = {ri} s)")


def walk(cfg: WalkerConfig, reset: str = "none", seconds: float = 10.0, fixed_trunk: bool = False,
         out_dir: str | Path | None = None, progress_bar: bool = True, figures: bool = True) -> dict:
    """Run the walk protocol; write the outputs to ``out_dir`` (if given); return the metrics.

    Every input is checked, and the output folder made writable, before anything is simulated.
    """
    state_mod.reset_mode_code(reset)
    if not (0 < seconds <= 3600):
        raise ConfigError(f"seconds = {seconds}: allowed range is (0, 3600] s")
    if fixed_trunk and reset != "none":
        raise ConfigError("--fixed-trunk has no ground contact: reset must be 'none'")
    settle = cfg.walk.settle_s if reset != "none" else 0.0
    check_duration(cfg, seconds, settle)
    out = outputs.prepare_dir(out_dir) if out_dir is not None else None
    w = walker.make_walker(cfg, fixed_trunk)
    dt = w.dt
    settle_steps = steps_of("walk.settle_s", settle, dt)
    total_steps = settle_steps + steps_of("--seconds", seconds, dt)
    every = steps_of("sim.record_interval_s", cfg.sim.record_interval_s, dt)
    p = walker.params_from_config(cfg, reset=reset, reset_start_s=settle, stop_s=total_steps * dt, xp=np)
    s = engine.init_batch(w, engine.batch([p]))
    bar = progress.Bar(f"walk reset={reset}", enabled=progress_bar)
    res = engine.rollout(w, engine.batch([p]), s, total_steps, recorder=engine.Recorder(every, engine.full_sample), snapshot=True, progress=bar)
    bar.close()
    rec = {k: v[0] for k, v in res.records.items()}
    fin = jax.tree_util.tree_map(lambda x: x[0], res.state)
    # Metrics of the counted part (after settling); steps stay absolute, as the event steps are.
    counted = {k: v[rec["step"] >= settle_steps] for k, v in rec.items()} if settle_steps else rec
    if counted["step"].size == 0:  # fell while settling
        counted = {k: v[-1:] for k, v in rec.items()}
    m = analysis.gait_metrics(cfg, w, counted, reset, start_step=settle_steps)
    ended = int(fin.outcome) != Outcome.WALKING
    m["seconds"] = max(0.0, float((counted["step"][-1] - settle_steps) * dt))
    m["settle_s"] = settle
    m["fell_while_settling"] = bool(ended and int(fin.outcome_step) <= settle_steps)
    # The time of the outcome is named for what it is: a fall, a stall or a numerical failure.
    t_out = float(int(fin.outcome_step) * dt) if ended else None
    m["outcome_time_s"] = t_out
    m["fall_time_s"] = t_out if int(fin.outcome) == Outcome.FELL else None
    m["dtype"] = str(p.f_max.dtype)
    m["device"] = str(jax.devices()[0])
    events = m.pop("events")
    metrics = jsonable(m)
    if out is not None:
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        np.savez_compressed(out / "trajectory.npz", **trajectory_arrays(cfg, w, rec, dict(m, events=events), reset))
        snap = jax.tree_util.tree_map(lambda x: x[0], res.snapshot)
        np.savez(out / "steady_state.npz", t=np.asarray(int(snap.step) * dt), reset=np.asarray(reset),
                 fixed_trunk=np.asarray(fixed_trunk), **state_mod.to_arrays(snap))
        (out / "config.toml").write_text(config_mod.dumps_toml(config_mod.config_to_dict(cfg)))
        if figures:
            from mjx_walker.io import plots
            traj = dict(np.load(out / "trajectory.npz"))
            plots.fig3_stick(traj, metrics, out / "fig3_stick.png")
            plots.fig4_comparison(traj, metrics, out / "fig4_comparison.png")
    return metrics


def load_state(path: str | Path, w: walker.Walker, p) -> state_mod.State:
    """A ``steady_state.npz`` back as a single-case :class:`~mjx_walker.state.State` (numpy arrays)."""
    try:
        z = dict(np.load(path, allow_pickle=False))
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read state file {path}: {exc}") from None
    like = jax.device_get(walker.init_state(w, p))
    return state_mod.from_arrays(z, like)
