"""The ``feedforward`` command: a walker's own eq. (5) excitation as a feedforward pattern of its phase.

Beyond the paper. From a ``walk`` run (its ``config.toml`` and ``trajectory.npz``), eq. (5)'s
excitation u_m is recomputed at every recorded sample from the recorded joint angles, rates and
oscillator phases (the same functions the step calls), pooled over both legs against each leg's own
phase, and fitted by least squares with a Fourier series of H harmonics (the basis of
``controller.feedforward``). The walker's config is written back with ``[feedforward]`` set: the
pattern and the feedback share. At share = 1 the walker is unchanged; lower shares move the command
from eq. (5)'s stiff length servo toward the pattern, which is what a feedback delay needs
(``docs/findings.md``, "On ground that slips and with human delays").

The run must have walked without a proprioceptive or motor delay (the recorded state is then what
eq. 5 saw) and without a feedforward of its own.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_walker.config import walker_config as config_mod
from mjx_walker.config.walker_config import MUSCLES, ConfigError
from mjx_walker.model import controller, walker


def basis(phi: np.ndarray, harmonics: int) -> np.ndarray:
    """(n, 2H+1) Fourier basis 1, cos k phi, sin k phi (k = 1..H), the rows of ``controller.feedforward``."""
    k = np.arange(1, harmonics + 1)
    return np.concatenate([np.ones((phi.size, 1)), np.cos(phi[:, None] * k), np.sin(phi[:, None] * k)], 1)


def _read_run(run: Path, window_s: float):
    """(config dict, config, trajectory, kept samples) of a walk run, checked."""
    cfg_path, traj_path = run / "config.toml", run / "trajectory.npz"
    for p in (cfg_path, traj_path):
        if not p.is_file():
            raise ConfigError(f"feedforward {run}: no {p.name} there (a `mjx-walker walk --out DIR` run directory)")
    raw = config_mod.load_dict(cfg_path)
    cfg = config_mod.config_from_dict(raw)
    de = cfg.delays
    for k in ("proprioceptive_ms", "motor_ms", "hip_loop_ms", "knee_loop_ms", "ankle_loop_ms"):
        if getattr(de, k):
            raise ConfigError(f"feedforward {run}: the run had delays.{k} = {getattr(de, k)}; the pattern is fitted "
                              "from a run without proprioceptive or motor delays (allowed: 0)")
    _refuse_trunk(cfg, f"feedforward {run}")
    if cfg.feedforward.harmonics:
        raise ConfigError(f"feedforward {run}: the run already had a feedforward (feedforward.harmonics = "
                          f"{cfg.feedforward.harmonics}); fit from a run of eq. (5) alone (allowed: 0)")
    d = np.load(traj_path)
    t = d["t"]
    if not 0 < window_s <= t[-1] - t[0]:
        raise ConfigError(f"--window {window_s} s: must be in (0, {t[-1] - t[0]:.3f}] s, the recorded run")
    if int(np.asarray(d["outcome"])[-1]) != 0:
        raise ConfigError(f"feedforward {run}: the walker did not walk to the end of the run (outcome "
                          f"{int(np.asarray(d['outcome'])[-1])}); fit from a run that walks")
    keep = t >= t[-1] - window_s
    return raw, cfg, d, keep


def _covered(phi: np.ndarray, harmonics: int, window_s: float) -> None:
    """A fit of H harmonics needs the whole cycle sampled: every one of 4H phase bins, and 2 samples a
    coefficient (otherwise the series is free between the samples and the written pattern arbitrary)."""
    bins = 4 * harmonics
    seen = np.unique((np.mod(phi, 2 * np.pi) / (2 * np.pi) * bins).astype(int) % bins).size
    if seen < bins or phi.size < 2 * (2 * harmonics + 1):
        raise ConfigError(f"--window {window_s} s with --harmonics {harmonics}: the window's phases fill {seen} of "
                          f"{bins} phase bins ({phi.size} samples of both legs); fitting {harmonics} harmonics needs "
                          "every bin and at least 2 samples a coefficient: widen --window (at least a gait cycle) or "
                          "lower --harmonics")


def _refuse_trunk(cfg, where: str) -> None:
    """The command at recorded states is eq. (5)'s (and a pattern's) only: the trunk-pitch term needs the
    contact state and the delay history, which a record lacks. A run (or walker) with it is refused."""
    if cfg.trunk.feedback:
        raise ConfigError(f"{where}: the walker has trunk.feedback = true; the command at recorded states is "
                          "computed for eq. (5) and a pattern only (allowed: false)")


def excitation_at(cfg, qpos, qvel, phi, share: float | None = None) -> np.ndarray:
    """The command ``walker.excitation`` gives at recorded states (n, nq), (n, nv), phases (n, 2): (n, 2, 9),
    from the undelayed lengths; ``share``: with that feedback share instead of the config's (1: eq. 5)."""
    _refuse_trunk(cfg, "feedforward")
    w = walker.make_walker(cfg)
    p = walker.params_from_config(cfg)
    if share is not None:
        p = p.replace(ff_share=jnp.asarray(share, p.ff_share.dtype))

    def u_of(q, v, ph):
        th, th_dot = walker.leg_angles(w, q, v)
        L, L_dot = walker.muscle_state(p, th, th_dot)
        return walker.excitation(p, L, L_dot, ph)

    dt = p.f_max.dtype
    return np.asarray(jax.vmap(u_of)(jnp.asarray(qpos, dt), jnp.asarray(qvel, dt), jnp.asarray(phi, dt)))


def excitation_of_run(run: Path, window_s: float, harmonics: int | None = None):
    """(config dict, phases (n,), excitations (n, 9)) of the last ``window_s`` of a walk run, both legs pooled;
    with ``harmonics`` the window must cover the cycle for a fit of that many (``_covered``)."""
    raw, cfg, d, keep = _read_run(run, window_s)
    if harmonics is not None:
        _covered(np.asarray(d["phi"][keep]).reshape(-1), harmonics, window_s)
    u = excitation_at(cfg, d["qpos"][keep], d["qvel"][keep], d["phi"][keep])
    return raw, np.asarray(d["phi"][keep]).reshape(-1), u.reshape(-1, len(MUSCLES))


def fit(run: str | Path, harmonics: int, share: float, window_s: float = 10.0):
    """(config dict with ``[feedforward]`` set, report): the least-squares pattern of the run's excitation."""
    if not 1 <= harmonics <= 30:
        raise ConfigError(f"--harmonics {harmonics}: allowed 1 to 30")
    if not 0 <= share <= 1:
        raise ConfigError(f"--share {share}: allowed 0 to 1")
    raw, phi, u = excitation_of_run(Path(run), window_s, harmonics)
    X = basis(phi, harmonics)
    coef, *_ = np.linalg.lstsq(X, u, rcond=None)  # (2H+1, 9)
    pattern = np.asarray(controller.feedforward(jnp.asarray(coef), jnp.asarray(phi)))
    fitted = np.clip(pattern, 0.0, 1.0)
    rms = np.sqrt(((fitted - u) ** 2).mean(0))
    raw = dict(raw)
    raw["feedforward"] = {"harmonics": harmonics, "share": share,
                          **{m: [float(c) for c in coef[:, i]] for i, m in enumerate(MUSCLES)}}
    try:
        config_mod.config_from_dict(raw)  # the written config must load
    except ConfigError as exc:
        raise ConfigError(f"--harmonics {harmonics}, --window {window_s} s: the fitted pattern is not a valid config "
                          f"({exc}); lower --harmonics or widen --window") from None
    report = {"samples": int(phi.size), "window_s": window_s, "harmonics": harmonics, "share": share,
              "rms_error": {m: float(rms[i]) for i, m in enumerate(MUSCLES)},
              "mean_excitation": {m: float(u[:, i].mean()) for i, m in enumerate(MUSCLES)}}
    return raw, report


def write(run: str | Path, out: str | Path, harmonics: int, share: float, window_s: float = 10.0) -> dict:
    """Fit and write the walker TOML with its pattern to ``out``; returns the report."""
    from mjx_walker.config import outputs

    out = outputs.check_file_target(out)
    if out.resolve() == (Path(run) / "config.toml").resolve():
        raise ConfigError(f"--out {out}: is the run's own config.toml (the fit reads it); write another file")
    raw, report = fit(run, harmonics, share, window_s)
    head = (f"# {Path(run).name} with a feedforward pattern of its own eq. (5) excitation (mjx-walker feedforward "
            f"{run} --harmonics {harmonics} --share {share} --window {window_s}): fit RMS "
            + ", ".join(f"{m} {v:.3f}" for m, v in report["rms_error"].items()) + "\n")
    from mjx_walker.config import outputs

    text = head + config_mod.dumps_toml(raw)
    outputs.atomic_write(Path(out), lambda tmp: Path(tmp).write_text(text))
    return report


