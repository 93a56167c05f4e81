"""The ``walk`` experiment: one walker, one reset mode, its metrics, trajectory and figures.

Protocol (as the paper, Sec. 4.2): the walker starts from the config's initial state and walks
without phase reset; for a reset mode other than ``none`` it first settles for ``walk.settle_s``,
then the mode is switched on (phi_hat = phi at that instant) and the requested ``seconds`` are
counted from there. Outputs in the run directory:

- ``metrics.json``: :func:`mjx_walker.analysis.gait_metrics` of the counted part;
- ``trajectory.npz``: the whole recorded time series (settling included, ``t`` in s);
- ``steady_state.npz``: the state at the last right heel contact (a restartable snapshot);
- ``fig3_stick.png``, ``fig4_comparison.png`` (``plots``), drawn from the files above;
- ``config.toml``: the resolved config of the run.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import numpy as np

from . import analysis, config as config_mod, model, rollout
from .analysis import jsonable
from .config import WalkerConfig


def trajectory_arrays(cfg: WalkerConfig, w: model.Walker, rec: dict, m: dict, reset: str) -> dict[str, np.ndarray]:
    """The arrays of ``trajectory.npz`` (see README) from a record dict and its metrics."""
    pts = rec["points"]
    names = rollout.POINTS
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


def walk(cfg: WalkerConfig, reset: str = "none", seconds: float = 10.0, fixed_trunk: bool = False,
         out_dir: str | Path | None = None, progress: bool = True, figures: bool = True) -> dict:
    """Run the walk protocol; write the outputs to ``out_dir`` (if given); return the metrics."""
    model.reset_mode_code(reset)
    if not (0 < seconds <= 3600):
        raise config_mod.ConfigError(f"seconds = {seconds}: allowed range is (0, 3600] s")
    if fixed_trunk and reset != "none":
        raise config_mod.ConfigError("--fixed-trunk has no ground contact: reset must be 'none'")
    w = model.make_walker(cfg, fixed_trunk)
    settle = cfg.walk.settle_s if reset != "none" else 0.0
    settle_steps = int(round(settle / w.dt))
    p = model.params_from_config(cfg, reset=reset, reset_start_s=settle)
    s = model.init_state(w, p)
    total = settle + seconds
    prog = rollout.Progress(total_s=total, label=f"walk reset={reset}") if progress else None
    s, snap, rec = rollout.run(w, p, s, total, cfg.sim.record_interval_s, progress=prog)
    # Metrics of the counted part (after settling); steps stay absolute, as the event steps are.
    counted = {k: v[rec["step"] >= settle_steps] for k, v in rec.items()} if settle_steps else rec
    if counted["step"].size == 0:  # fell while settling
        counted = {k: v[-1:] for k, v in rec.items()}
    m = analysis.gait_metrics(cfg, w, counted, reset, start_step=settle_steps)
    m["seconds"] = max(0.0, float((counted["step"][-1] - settle_steps) * w.dt))
    m["settle_s"] = settle
    m["fell_while_settling"] = bool(int(s.outcome) != model.Outcome.WALKING and int(s.outcome_step) <= settle_steps)
    m["fall_time_s"] = (float(int(s.outcome_step) * w.dt) if int(s.outcome) != model.Outcome.WALKING else None)
    m["dtype"] = str(p.f_max.dtype)
    m["device"] = str(jax.devices()[0])
    events = m.pop("events")
    metrics = jsonable(m)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        np.savez_compressed(out / "trajectory.npz", **trajectory_arrays(cfg, w, rec, dict(m, events=events), reset))
        snap_np = jax.device_get(snap)
        np.savez(out / "steady_state.npz", t=np.asarray(int(snap_np.step) * w.dt), reset=np.asarray(reset),
                 fixed_trunk=np.asarray(fixed_trunk),
                 **{f: np.asarray(getattr(snap_np, f)) for f in ("qpos", "qvel", "phi", "phi_hat",
                                                                   "in_contact", "touching", "anchor", "step")})
        (out / "config.toml").write_text(config_mod.dumps_toml(config_mod.config_to_dict(cfg)))
        if figures:
            from . import plots
            traj = dict(np.load(out / "trajectory.npz"))
            plots.fig3_stick(traj, metrics, out / "fig3_stick.png")
            plots.fig4_comparison(traj, metrics, out / "fig4_comparison.png")
    return metrics


def load_snapshot(path: str | Path) -> rollout.Snapshot:
    """Read a ``steady_state.npz`` back into a :class:`rollout.Snapshot` (numpy arrays)."""
    z = np.load(path)
    return rollout.Snapshot(**{f: z[f] for f in ("qpos", "qvel", "phi", "phi_hat", "in_contact", "touching",
                                                  "anchor", "step")})
