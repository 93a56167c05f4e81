"""Batched calibration search (CMA-ES) for a stable, human-like gait in all four reset modes.

The parameters the paper does not fix (or fixes only partly) are searched within bounds given in a
calibration TOML (``configs/calibrate.toml``); each generation's whole population is one vmapped,
jitted rollout (:mod:`mjx_walker.engine`). Each candidate runs as 4 cases, one per reset mode: every
case walks ``settle_s`` without reset, then its mode is switched on (phi_hat = phi) and the horizon
is counted from there. The ankle-gain statement of Sec. 3.2 is kept as a constraint: strength
parameters of the ankle muscles scale F-bar and L-bar together (``scale_pair``), which leaves
kappa M^2 F / L-bar unchanged while changing the torque capacity F M.

Objective (minimised), per candidate:
  J = w_survive * sum_modes (1 - t_survived / (settle + horizon)) (falls, stalls, instability)
    + sum_terms min(cap, ((value - target) / tolerance)^2)       (the 'none' case's steady gait, or with
                                                                  gait_modes = "all" the mean over modes)
    + w_push * sum_pushes (1 - t_survived_after_push / push_horizon) ([[push]] constraints)
    + w_bars * sum_bars min(1, distance outside the bar / bar width)  (the acceptance bars, mean over modes)
Terms: speed, cycle time, duty factor, joint-angle RMS (hip, knee, ankle), vertical GRF peaks,
the largest horizontal GRF of the mean cycle, the vertical and horizontal GRFs' RMS against Winter's
trial (``grf_rms_vertical``, ``grf_rms_horizontal``), touchdowns per stride of each foot; over stance, the
horizontal GRF's braking and propulsion peaks, the fraction of stance inside Winter's mean +- 2 SD, its
number of sign changes (``grf_x_sign_changes``: a count a search can lower step by step) and whether it has
one braking then one propulsive phase (``analysis.gait.horizontal_grf_stance``). The bars are
:data:`GAIT_BARS`, and with ``grf_x_bars = true`` also :data:`GRF_X_BARS`. A case that stalls (hip advances less than
``stall_min_progress_m`` in ``stall_window_s``) ends there: standing still is not walking.
``[[push]]`` constraints (e.g. the paper's Fig. 6 recoveries) add pushed cases: walk ``settle_s``,
switch the mode on, walk ``push_lead_s``, push, and count survival for ``push_horizon_s``.

Curriculum: the horizon grows through ``horizons_s`` once the generation's best candidate survives
the current horizon in every mode counted; reset modes other than 'none' (and the pushes) enter the
objective from ``modes_from_horizon_s`` on. Several seeds (``--seeds 1-8``) run independent searches
whose populations share one batched rollout per generation, each in ``out/seed-<k>/``; several specs
(``mjx-walker calibrate A.toml B.toml``: e.g. one stage from each walker of an ensemble) share it the same
way, each in ``out/<spec stem>/`` (and ``out/<spec stem>/seed-<k>/`` with ``--seeds``), and so does one spec
searched from several walkers (``--bases W1 W2 ...`` in place of its ``base_config``), each in
``out/<walker stem>/``. Outputs per
search: ``state.pkl`` (resumable), ``history.csv``, ``best.toml`` (a full walker config),
``best.json`` (its metrics), ``convergence.png``.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import gc
import json
import math
import pickle
import sys
import time
import warnings
from pathlib import Path

import jax
import numpy as np

from mjx_walker.analysis import gait as analysis
from mjx_walker.model import body
from mjx_walker.config import walker_config as config_mod
from mjx_walker import engine
from mjx_walker.config import outputs
from mjx_walker.config import schema
from mjx_walker.model import walker
from mjx_walker.analysis.gait import jsonable
from mjx_walker.config.walker_config import RESET_MODES, ConfigError, steps_of
from mjx_walker.config.schema import choice, flag, integer, mapping, number, numbers, table, tables, text, texts
from mjx_walker.model.state import Outcome, reset_mode_code

OBJECTIVE_TERMS = ("speed_m_s", "cycle_s", "duty_factor", "rms_hip", "rms_knee", "rms_ankle",
                   "grf_first", "grf_second", "grf_x_peak", "grf_rms_vertical", "touchdowns_r", "touchdowns_l",
                   "grf_x_braking", "grf_x_propulsion", "grf_x_in_band", "grf_x_brake_propel",
                   "grf_rms_horizontal", "grf_x_sign_changes")


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One searched coordinate, mapped from the unit interval.

    kind 'set': value = lo + u (hi - lo) written to every key;
    kind 'scale': factor = lo (hi / lo)^u multiplying every key's base value (log scale);
    kind 'scale_pair': as 'scale' (used for F-bar and L-bar together: gain-preserving).
    A scale may name a list-valued key (a muscle's ``feedforward`` pattern): every element is multiplied.
    """

    kind: str = choice(("set", "scale", "scale_pair"))
    lo: float = number(-1e9, 1e9, "", "lower bound (value for 'set', factor for scales)")
    hi: float = number(-1e9, 1e9, "", "upper bound")
    key: str = text("one dotted walker config key", default="")
    keys: tuple = texts("several keys moved together", default=())
    name: str = text("a label", default="")

    def validate(self, path: str) -> None:
        if bool(self.key) == bool(self.keys):
            raise ConfigError(f"[{path}]: give exactly one of key = \"...\" or keys = [\"...\", ...]")
        if not self.lo < self.hi:
            raise ConfigError(f"{path}.lo, hi = {self.lo}, {self.hi}: need lo < hi")
        if self.kind != "set" and self.lo <= 0:
            raise ConfigError(f"{path}.lo = {self.lo}: a scale factor must be > 0")
        for i, k in enumerate(self.all_keys):
            where = f"{path}.{'key' if self.key else f'keys[{i}]'}"
            if body.is_model_key(k):
                what = f"[{k.split('.')[0]}]" if k.split(".")[0] in body.MODEL_SECTIONS else f"'{k}'"
                raise ConfigError(f"{where} = '{k}': {what} defines the compiled model and cannot be searched "
                                  f"(searchable: every key but {body.MODEL_TEXT})")
            try:
                meta = config_mod.field_spec(k)
            except ConfigError as exc:
                raise ConfigError(f"{where}: {exc}") from None
            if meta.get("kind") != "number" and not (meta.get("kind") == "numbers" and self.kind != "set"):
                raise ConfigError(f"{where} = '{k}': not a real-valued parameter"
                                  + (" (a list of numbers can be searched with a scale kind only, 'scale' or 'scale_pair')"
                                     if meta.get("kind") == "numbers" else ""))
            if self.kind == "set":
                for b, v in (("lo", self.lo), ("hi", self.hi)):
                    schema.check_value(f"{path}.{b} (for {k})", v, meta)

    @property
    def all_keys(self) -> tuple[str, ...]:
        return (self.key,) if self.key else tuple(self.keys)

    @property
    def label(self) -> str:
        return self.name or self.all_keys[0]

    def value(self, u: float) -> float:
        u = min(1.0, max(0.0, float(u)))  # CMA-ES samples inside its bounds; this only guards rounding
        if self.kind == "set":
            return self.lo + u * (self.hi - self.lo)
        return self.lo * (self.hi / self.lo) ** u

    def unit(self, v: float) -> float:
        if self.kind == "set":
            return (v - self.lo) / (self.hi - self.lo)
        return math.log(v / self.lo) / math.log(self.hi / self.lo)


@dataclasses.dataclass(frozen=True)
class ObjectiveSpec:
    w_survive: float = number(0, 1e6, "", "weight of the survival term", default=100.0)
    cap: float = number(0, 1e6, "", "cap of each gait term", lo_open=True, default=25.0)
    w_push: float = number(0, 1e6, "", "weight of the [[push]] constraints", default=100.0)
    w_bars: float = number(0, 1e6, "", "weight of the gait bars missed (each bar, each mode with metrics: its "
                           "distance outside the bar over the bar's width, at most 1)", default=0.0)
    targets: dict = mapping("term = target value", default={})
    tolerances: dict = mapping("term = tolerance (> 0)", default={})

    def validate(self, path: str) -> None:
        terms = list(self.targets) + [t for t in self.tolerances if t not in self.targets]
        for t in terms:  # unknown names first: a typo is reported as a typo, not as a missing pair
            if t not in OBJECTIVE_TERMS:
                raise ConfigError(f"objective term '{t}' unknown{schema.did_you_mean(t, OBJECTIVE_TERMS)} "
                                  f"(known: {', '.join(OBJECTIVE_TERMS)})")
        for t in terms:
            if t not in self.targets or t not in self.tolerances:
                raise ConfigError(f"objective term '{t}': objective.targets and objective.tolerances must both give it")
            schema.check_number(f"objective.targets.{t}", self.targets[t], {"lo": -1e6, "hi": 1e6})
            schema.check_number(f"objective.tolerances.{t}", self.tolerances[t], {"lo": 0, "hi": 1e6, "lo_open": True})


@dataclasses.dataclass(frozen=True)
class PushSpec:
    """A pushed case the candidate must survive (e.g. the paper's Fig. 6 recoveries)."""

    mode: str = choice(RESET_MODES)
    magnitude_N: float = number(-1e4, 1e4, "N")
    timing_pct: float = number(0, 100, "%", "onset after a right heel contact, % of the 1.0 s cycle", hi_open=True)
    duration_s: float = number(0, 10, "s", lo_open=True, default=0.1)


@dataclasses.dataclass(frozen=True)
class CalibSpec:
    """A calibration TOML (``configs/calibrate.toml``)."""

    base_config: str = text("the walker config the search starts from (path relative to this file, or a name)")
    seed: int = integer(0, 2 ** 31 - 1)
    population: int = integer(4, 100000)
    sigma0: float = number(1e-3, 1.0)
    max_generations: int = integer(1, 100000)
    settle_s: float = number(0, 600, "s")
    horizons_s: tuple = numbers(0, 3600, "s", increasing=True, max_len=100)
    modes_from_horizon_s: float = number(0, 1e4, "s")
    record_last_s: float = number(1, 600, "s")
    record_interval_s: float = number(1e-4, 1, "s")
    overrides: dict = mapping("walker config values for the search only (e.g. the stall rule)", default={})
    objective: ObjectiveSpec = table(default=ObjectiveSpec())
    param: tuple[ParamSpec, ...] = tables("searched parameters", max_len=500, default=())
    push: tuple[PushSpec, ...] = tables("pushes to survive", max_len=64, default=())
    push_lead_s: float = number(0, 600, "s", "walked with the mode on before a [[push]]", default=5.0)
    push_horizon_s: float = number(0, 3600, "s", "a [[push]] counts survival this long", lo_open=True, default=10.0)
    gait_modes: str = choice(("none", "all"), "whose gait the objective's terms measure: the 'none' case's, or "
                             "the mean over every counted mode (metrics recorded in every mode)", default="none")
    stop_on_accept: bool = flag("end a search at the first generation with an accepted candidate (every mode walks "
                                "the last horizon, every gait bar met in every mode, every [[push]] survived)",
                                default=False)
    grf_x_bars: bool = flag("also hold every mode to the horizontal-GRF bars (GRF_X_BARS: stance inside Winter's "
                            "mean +- 2 SD, braking and propulsion peaks, one braking then one propulsive phase), in "
                            "the bar term and in acceptance", default=False)

    def validate(self, path: str) -> None:
        if not self.param:
            raise ConfigError("no [[param]] to search")
        if any(h <= 0 for h in self.horizons_s):
            raise ConfigError(f"horizons_s = {list(self.horizons_s)}: each must be > 0 s")
        for k, v in self.overrides.items():
            schema.check_value(f"overrides.\"{k}\"", v, config_mod.field_spec(k))


@dataclasses.dataclass(frozen=True)
class Calibration:
    """A loaded calibration: the spec, its base config (resolved) and what it implies."""

    spec: CalibSpec
    path: Path
    base_config: Path
    base: dict

    def __getattr__(self, name):  # spec fields read through (calib.population, ...)
        return getattr(self.spec, name)

    @property
    def params(self) -> tuple[ParamSpec, ...]:
        return self.spec.param


def load_spec(path: str | Path, base_config: str | Path | None = None) -> Calibration:
    """Read and validate a calibration TOML, its base config and every bound against it.

    ``base_config`` (a shipped config's name or a path from the working directory) replaces the spec's
    own: the same stage searched from another walker (``calibrate --bases``)."""
    path = Path(path)
    spec = schema.build(CalibSpec, schema.read_toml(path, "calibration spec"), "")
    if base_config is None:
        base_path = config_mod.resolve_config(spec.base_config, path.parent)
    else:
        base_path = config_mod.resolve_config(str(base_config))
    base = config_mod.load_dict(base_path)
    where = "base_config" if base_config is None else "--bases"
    try:
        cfg = config_mod.config_from_dict(base)
    except ConfigError as exc:
        raise ConfigError(f"{where} {base_path}: {exc}") from None
    dt = cfg.sim.dt_s
    steps_of("settle_s", spec.settle_s, dt)
    steps_of("record_interval_s", spec.record_interval_s, dt, allow_zero=False)
    for i, h in enumerate(spec.horizons_s):
        steps_of(f"horizons_s[{i}]", h, dt)
    first_of: dict[str, int] = {}
    for i, prm in enumerate(spec.param):
        for k in prm.all_keys:
            # a key searched twice: the later coordinate overwrites the earlier, which then moves nothing
            if k in first_of:
                raise ConfigError(f"param[{i}]: '{k}' is searched by param[{first_of[k]}] already; each key may be "
                                  f"searched by one param only")
            first_of[k] = i
            try:
                v = config_mod.get_dotted(base, k)
            except ConfigError:
                v = None
            if prm.kind != "set":
                if v is None:
                    raise ConfigError(f"param[{i}]: '{k}' is not in the base config, so it cannot be scaled")
                meta = config_mod.field_spec(k)
                for b, f in (("lo", prm.lo), ("hi", prm.hi)):
                    shown = k if isinstance(v, (list, tuple)) else f"{k} = {v}"
                    schema.check_value(f"param[{i}].{b}: {shown} x {f}", _scaled(v, f), meta)
    c = Calibration(spec=spec, path=path, base_config=base_path, base=base)
    try:
        x0_of(c, base)  # the base walker must lie inside every bound
    except ConfigError as exc:
        raise ConfigError(f"{where} {base_path}: {exc}") from None
    d = copy.deepcopy(base)  # the search's own values, all together (one may need another), must make a valid config
    for k, v in spec.overrides.items():
        config_mod.set_dotted(d, k, v)
    config_mod.config_from_dict(d)
    return c


def candidate_values(calib: Calibration, base: dict, u: np.ndarray, memo: dict | None = None) -> dict:
    """``{dotted key: value}`` a candidate (unit-cube coordinates ``u``) sets on its base walker: the spec's
    overrides, then each parameter's value (a 'scale' of the value before it), in that order. ``memo``: a
    dict the base's values are kept in between calls."""
    memo = {} if memo is None else memo
    vals = dict(calib.spec.overrides)
    for prm, ui in zip(calib.params, u):
        v = prm.value(ui)
        for k in prm.all_keys:
            if prm.kind == "set":
                vals[k] = v
                continue
            if k not in vals and k not in memo:
                memo[k] = config_mod.get_dotted(base, k)
            vals[k] = _scaled(vals[k] if k in vals else memo[k], v)
    return vals


def candidate_dict(calib: Calibration, base: dict, u: np.ndarray) -> dict:
    """The config mapping of one candidate (unit-cube coordinates ``u``)."""
    d = _copy_tree(base)
    for k, v in candidate_values(calib, base, u).items():
        config_mod.set_dotted(d, k, v)
    return d


def candidate_config(calib: Calibration, base: dict, base_cfg: config_mod.WalkerConfig,
                     u: np.ndarray, memo: dict | None = None) -> config_mod.WalkerConfig:
    """The validated config of one candidate: ``config_from_dict(candidate_dict(...))``, made from the built
    base walker ``base_cfg`` by checking only what the candidate changes (``schema.rebuild``)."""
    changes: dict = {}
    for k, v in candidate_values(calib, base, u, memo).items():
        node = changes
        *tables, leaf = k.split(".")
        for t in tables:
            node = node.setdefault(t, {})
        node[leaf] = v
    return schema.rebuild(base_cfg, changes)


def _copy_tree(x):
    """A copy of a parsed TOML tree (tables, arrays, scalars): ``copy.deepcopy``'s result at a fraction
    of its cost (a generation copies the base walker once per candidate)."""
    if isinstance(x, dict):
        return {k: _copy_tree(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_copy_tree(v) for v in x]
    return copy.deepcopy(x) if not isinstance(x, (str, int, float, bool, type(None))) else x


def _scaled(value, factor: float):
    """A config value times a scale factor: a number, or every element of a list (a feedforward pattern)."""
    return [float(e) * factor for e in value] if isinstance(value, (list, tuple)) else float(value) * factor


def x0_of(calib: Calibration, base: dict) -> np.ndarray:
    """Start of the search: exactly the base config's values (scales at 1).

    A base value outside its parameter's bounds is an error: moving the start onto the bound would
    start the search from a walker other than the base (which may not walk at all)."""
    x = []
    for i, prm in enumerate(calib.params):
        v = float(config_mod.get_dotted(base, prm.all_keys[0])) if prm.kind == "set" else 1.0
        if prm.kind == "set":
            others = {k: float(config_mod.get_dotted(base, k)) for k in prm.all_keys[1:]}
            if any(o != v for o in others.values()):
                raise ConfigError(f"param[{i}] ({prm.label}): kind 'set' writes one value to every key, but the base "
                                  f"config's values differ ({prm.all_keys[0]} = {v:g}, "
                                  + ", ".join(f"{k} = {o:g}" for k, o in others.items())
                                  + "): the search would not start at the base walker; use kind 'scale'")
        if not prm.lo <= v <= prm.hi:
            what = f"{prm.all_keys[0]} = {v:g} in the base config" if prm.kind == "set" else "the base (factor 1)"
            raise ConfigError(f"param[{i}] ({prm.label}): {what} lies outside [lo, hi] = [{prm.lo:g}, {prm.hi:g}]; "
                              "widen the bounds so that the search starts from the base walker")
        x.append(prm.unit(v))
    return np.asarray(x)


@dataclasses.dataclass(frozen=True)
class Job:
    """One case of an evaluation: a config walked in a mode (optionally pushed)."""

    cfg: config_mod.WalkerConfig
    mode: str
    settle_s: float
    horizon_s: float
    metrics: bool = False
    push_N: float = 0.0
    push_after_s: float = 0.0
    """A push starts at the first right heel contact from this time on, plus ``push_delay_s``."""
    push_delay_s: float = 0.0
    push_s: float = 0.1


def job_batch(w: walker.Walker, jobs: list[Job], record_last_s: float, record_interval_s: float):
    """The batch of ``jobs`` for one rollout: ``(p, s, total, recorder)``, parameters and initial states (host
    arrays, case axis first), the steps to run (whole record intervals) and what to record (None: no job
    asks for metrics). Raises ConfigError where a job's config differs from the compiled model ``w``."""
    dt = w.dt
    every = steps_of("record_interval_s", record_interval_s, dt, allow_zero=False)
    ends, made, of, checked = [], {}, [], set()
    for i, j in enumerate(jobs):
        if id(j.cfg) not in checked:  # (a candidate's modes share its config: checked once)
            diff = body.model_differences(j.cfg, w.key)
            if diff:
                raise ConfigError(f"job {i}: its config differs from the compiled model in {', '.join(diff)}: cases of "
                                  f"one batch must share {body.MODEL_TEXT}")
            checked.add(id(j.cfg))
        total = j.settle_s + j.horizon_s
        key = (id(j.cfg), j.settle_s, total)  # a candidate's modes differ only in the reset mode's code
        if key not in made:
            made[key] = (len(made), j)
        of.append(made[key][0])
        ends.append(steps_of("horizon", total, dt))
    # one batch of the distinct parameters, gathered to the jobs; what differs by job set on the whole batch
    firsts = [j for _, j in made.values()]
    p = engine.take(walker.params_from_configs([j.cfg for j in firsts], [j.mode for j in firsts],
                                               [j.settle_s for j in firsts],
                                               [j.settle_s + j.horizon_s for j in firsts]), np.asarray(of))
    pushed = np.array([j.push_N != 0 for j in jobs])
    p = p.replace(reset_mode=np.array([reset_mode_code(j.mode) for j in jobs], np.asarray(p.reset_mode).dtype))
    if pushed.any():
        def per_job(leaf, f):  # the pushed jobs' values, the others' as made
            x = np.array(leaf)
            x[pushed] = [f(j) for j in jobs if j.push_N]
            return x
        p = p.replace(push_force=per_job(p.push_force, lambda j: j.push_N),
                      push_trigger=per_job(p.push_trigger, lambda j: steps_of("push after", j.push_after_s, dt)),
                      push_delay=per_job(p.push_delay, lambda j: round(j.push_delay_s / dt)),
                      push_steps=per_job(p.push_steps, lambda j: steps_of("push duration", j.push_s, dt)))
    s = engine.init_batch(w, p)
    total = max(ends)
    total = int(math.ceil(total / every) * every)
    rec_cases = [i for i, j in enumerate(jobs) if j.metrics]
    rec_from = max(0, total - steps_of("record_last_s", record_last_s, dt) - int(round(1.0 / dt)))
    rec = engine.Recorder(every, engine.lean_sample, from_step=rec_from, cases=tuple(rec_cases)) if rec_cases else None
    return p, s, total, rec


def evaluate_jobs(w: walker.Walker, jobs: list[Job], record_last_s: float, record_interval_s: float,
                  progress=None, programs: dict | None = None, tracking: bool = True,
                  on_rollout=None) -> tuple[list[dict], dict]:
    """Run every job in one batched rollout (the engine); per job: survival, outcome, metrics if asked.

    ``t_survived`` counts from t = 0 (settling included) up to ``settle + horizon``; for a pushed job
    ``t_after_push`` counts from the push onset. ``programs``: a dict the rollout's
    :class:`engine.Programs` are kept in between calls, by setup (a search's generations then trace,
    lower and load their program once); the caller closes them. ``tracking``: also the metrics' tracking
    RMS (``analysis.gait_metrics``; a search's generations leave it out: no objective term or bar reads it).
    ``on_rollout``: called as the rollout starts (the batch made).
    """
    t0 = time.perf_counter()
    dt = w.dt
    p, s, total, rec = job_batch(w, jobs, record_last_s, record_interval_s)
    rec_cases = list(rec.cases) if rec is not None else []
    chunk = engine.default_chunk(total, dt, rec)
    t1 = time.perf_counter()
    if on_rollout is not None:
        on_rollout()
    res = engine.rollout(w, p, s, total, chunk_steps=chunk, recorder=rec, progress=progress,
                         programs=_kept_programs(programs, w, p, (chunk, rec, (), 1)))
    t2 = time.perf_counter()
    outcome = np.asarray(res.state.outcome)
    ostep = np.asarray(res.state.outcome_step).astype(np.int64)
    push_at = np.asarray(res.state.push_at).astype(np.int64)
    metrics = {}
    if rec_cases and res.records is not None:  # the recorded cases' gait, measured together
        rj = [jobs[i] for i in rec_cases]
        ms = analysis.gait_metrics_batch([j.cfg for j in rj], w, res.records, [j.mode for j in rj],
                                         [steps_of("settle", j.settle_s, dt) for j in rj], tracking=tracking)
        for i, m in zip(rec_cases, ms):
            m.pop("events", None)
            if not tracking:
                m.pop("tracking_rms_deg", None)  # not measured
            metrics[i] = m
    out = []
    for i, j in enumerate(jobs):
        tot = j.settle_s + j.horizon_s
        t = tot if outcome[i] == Outcome.WALKING else float(np.clip(ostep[i] * dt, 0.0, tot))
        r = {"t_survived": t, "total_s": tot, "outcome": Outcome(int(outcome[i])).name.lower()}
        if j.push_N:  # a push never armed (no heel contact) counts as not survived
            r["t_after_push"] = max(0.0, t - push_at[i] * dt) if push_at[i] >= 0 else 0.0
        if i in metrics:
            r["metrics"] = metrics[i]
        out.append(r)
    info = {"cases": len(jobs), "wall_s": res.info["wall_s"], "run_s": res.info["run_s"],
            "sim_s_per_wall_s": res.info["steps_computed"] * dt / max(res.info["wall_s"], 1e-9),
            # where the evaluation's time went: the batch made, the rollout, the gait measured
            "prepare_s": t1 - t0, "rollout_s": t2 - t1, "metrics_s": time.perf_counter() - t2}
    return out, info


def _kept_programs(kept: dict | None, w: walker.Walker, p, setup: tuple) -> engine.Programs | None:
    """The programs of ``setup`` kept in ``kept`` (made there if new, or remade if the batch ``p`` lacks the
    fused kernel's constants they were made with); None without ``kept`` (the rollout makes its own)."""
    if kept is None:
        return None
    prog = kept.get(setup)
    if prog is not None and not prog.fits(p):  # another walker's constants: they would give it wrong results
        prog.close(wait=False)
        prog = None
    if prog is None:
        prog = kept[setup] = engine.Programs(w, *setup)
    return prog


def gait_terms(m: dict | None) -> dict[str, float]:
    """The objective's gait quantities from a metrics dict (NaN where not measurable)."""
    nan = float("nan")
    if m is None:
        return {t: nan for t in OBJECTIVE_TERMS}
    g = m.get("grf_peaks_bw", {})
    rms = m.get("rms_deg", {})
    gx = m.get("grf_x_stance") or {}
    return {"speed_m_s": m.get("speed_m_s", nan), "cycle_s": m.get("cycle_s", nan),
            "duty_factor": m.get("duty_factor", nan), "rms_hip": rms.get("hip", nan),
            "rms_knee": rms.get("knee", nan), "rms_ankle": rms.get("ankle", nan),
            "grf_first": g.get("first", nan), "grf_second": g.get("second", nan),
            "grf_x_peak": m.get("grf_x_peak_bw", nan),
            "grf_rms_vertical": m.get("grf_rms_bw", {}).get("vertical", nan),
            "grf_rms_horizontal": m.get("grf_rms_bw", {}).get("horizontal", nan),
            "touchdowns_r": m.get("touchdowns_per_stride", nan),
            "touchdowns_l": m.get("left_touchdowns_per_stride", nan),
            "grf_x_braking": gx.get("braking_peak_bw", nan), "grf_x_propulsion": gx.get("propulsion_peak_bw", nan),
            "grf_x_in_band": gx.get("in_band_fraction", nan),
            "grf_x_sign_changes": float(gx.get("sign_changes", nan)),
            "grf_x_brake_propel": nan if gx.get("braking_then_propulsion") is None
            else float(bool(gx["braking_then_propulsion"]))}


def objective(calib, res: dict, modes_counted: tuple[str, ...]) -> float:
    """J of one candidate (see module docstring); lower is better. ``res``: t_survived per mode,
    total_s, metrics of the 'none' case, and optionally push survival fractions ``push_frac``."""
    spec = calib.spec if isinstance(calib, Calibration) else calib
    obj = spec.objective
    surv = sum(1.0 - res["t_survived"][m] / res["total_s"] for m in modes_counted)
    J = obj.w_survive * surv
    by_mode = res.get("metrics_by_mode") or {}
    if spec.gait_modes == "all" and all(m in by_mode for m in modes_counted):
        gait = [by_mode[m] for m in modes_counted]  # the mean over the counted modes
    else:
        gait = [res.get("metrics")]
    for met in gait:
        terms = gait_terms(met)
        for t in obj.targets:
            v = terms[t]
            pen = obj.cap if not np.isfinite(v) else min(obj.cap, ((v - obj.targets[t]) / obj.tolerances[t]) ** 2)
            J += pen / len(gait)
    J += obj.w_push * sum(1.0 - f for f in res.get("push_frac", ()))
    if obj.w_bars:  # the bars of every counted mode with metrics (acceptance asks them of every mode)
        bars = [by_mode[m] for m in modes_counted if m in by_mode] or gait
        J += obj.w_bars * sum(bar_excess(m, spec.grf_x_bars) for m in bars) / len(bars)
    return float(J)


def bar_excess(m: dict | None, grf_x: bool = False) -> float:
    """How far one mode's gait lies outside the :data:`GAIT_BARS` (with ``grf_x`` also the
    :data:`GRF_X_BARS`): per bar, the distance outside it over its width, at most 1 (1 where not
    measurable), summed over the bars."""
    terms = gait_terms(m)
    out = 0.0
    for k, (lo, hi) in bars_of(grf_x).items():
        v = terms[k]
        out += 1.0 if not np.isfinite(v) else min(1.0, max(0.0, lo - v, v - hi) / (hi - lo))
    return out


def _plot_history(hist: list[dict], path: Path) -> None:
    # a Figure of its own, not pyplot's: drawn on the outputs' thread, it leaves the caller's backend and figures alone
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    g = [h["generation"] for h in hist]
    fig = Figure(figsize=(8, 6))
    FigureCanvasAgg(fig)
    ax = fig.subplots(2, 1, sharex=True)
    ax[0].semilogy(g, [h["best_J"] for h in hist], label="best J")
    ax[0].semilogy(g, [h["median_J"] for h in hist], label="median J")
    ax[0].semilogy(g, [h["best_so_far_J"] for h in hist], "k--", label="best so far")
    ax[0].set_ylabel("objective J")
    ax[0].legend()
    ax[1].plot(g, [h["horizon_s"] for h in hist], label="horizon (s)")
    ax[1].plot(g, [h["best_min_survival_s"] for h in hist], label="best candidate: min survival over modes (s)")
    ax[1].set_xlabel("generation")
    ax[1].set_ylabel("s")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def parse_seeds(text_value: str | None, default: int) -> list[int]:
    """'1-8' -> [1..8], '1,3,5' -> [1, 3, 5], None -> [default]; ConfigError otherwise."""
    if text_value is None:
        return [default]
    out: list[int] = []
    try:
        for part in str(text_value).split(","):
            part = part.strip()
            if "-" in part[1:]:
                a, b = part.split("-", 1)
                lo, hi = int(a), int(b)
                if hi < lo or hi - lo > 1000:
                    raise ValueError
                out.extend(range(lo, hi + 1))
            else:
                out.append(int(part))
    except ValueError:
        raise ConfigError(f"--seeds {text_value!r}: expected e.g. 1-8 or 1,3,5 (at most 1000 seeds)") from None
    if any(not 0 <= s < 2 ** 31 for s in out) or len(set(out)) != len(out) or not out or len(out) > 1000:
        raise ConfigError(f"--seeds {text_value!r}: seeds must be 1 to 1000 distinct integers in [0, 2^31)")
    return out


def _fresh(calib: Calibration, seed: int) -> dict:
    import cma

    # Each search samples from its own generator: cma's "seed" alone seeds numpy's global one, which every search
    # of a batch would then share (seed k in a batch would not be seed k alone), and which a resumed state
    # would not carry. RandomState(seed) draws the same stream as the seeded global one, so a single search
    # samples what it always did.
    es = cma.CMAEvolutionStrategy(x0_of(calib, calib.base), calib.spec.sigma0,
                                  {"bounds": [0.0, 1.0], "popsize": calib.spec.population, "seed": seed, "verbose": -9,
                                   "randn": np.random.RandomState(seed).randn})
    return {"es": es, "generation": 0, "stage": 0, "best": None, "history": [], "wall_s": 0.0, "seed": seed}


def _load_states(calib, seeds: list[int], dirs: list[Path], resume: bool, log) -> list[dict]:
    """Each search's state: resumed from ``state.pkl`` (``resume``) or fresh."""
    spec = calib.spec
    states = []
    for k, d in zip(seeds, dirs):
        f = d / "state.pkl"
        if f.is_file() and not resume:
            raise ConfigError(f"{f} exists: pass --resume to continue it, or choose a new --out")
        if resume and f.is_file():
            try:
                st = pickle.loads(f.read_bytes())
            except Exception as exc:
                raise ConfigError(f"{f}: not a readable search state ({exc})") from None
            log(f"seed {k}: resumed at generation {st['generation']} (horizon {spec.horizons_s[st['stage']]} s)")
        else:
            st = _fresh(calib, k)
        states.append(st)
    return states


def _ask(calibs: list[Calibration], states: list[dict], live: list[int]):
    """One generation's candidates of every live search, as jobs of one batched evaluation: each
    candidate in each mode of its stage, and with every mode, the spec's pushed cases. Returns the
    jobs, each job's owner ``(search, candidate, mode, push index or None)`` and each search's asked
    ``(X, cfgs, horizon, modes)``. ``calibs[i]`` is search i's spec."""
    jobs, owners, asked = [], [], {}
    for i in live:
        st, calib = states[i], calibs[i]
        spec = calib.spec
        horizon = spec.horizons_s[st["stage"]]
        modes = RESET_MODES if horizon >= spec.modes_from_horizon_s else ("none",)
        X = st["es"].ask()
        cfgs = _candidate_configs(calib, X)
        asked[i] = (X, cfgs, horizon, modes)
        settle = spec.settle_s if modes != ("none",) else 0.0
        for c_i, c in enumerate(cfgs):
            for m in modes:
                jobs.append(Job(c, m, settle, horizon,
                                metrics=(m == "none" or spec.stop_on_accept or spec.gait_modes == "all")))
                owners.append((i, c_i, m, None))
            if modes != ("none",):
                for q_i, q in enumerate(spec.push):
                    # timing: % of the nominal cycle 2 pi / omega after the first right HC past the lead
                    delay = q.timing_pct / 100.0 * 2 * math.pi / c.cpg.omega_rad_s
                    jobs.append(Job(c, q.mode, spec.settle_s, spec.push_lead_s + spec.push_horizon_s + 2.0,
                                    push_N=q.magnitude_N, push_after_s=spec.settle_s + spec.push_lead_s,
                                    push_delay_s=delay, push_s=q.duration_s))
                    owners.append((i, c_i, q.mode, q_i))
    return jobs, owners, asked


def _candidate_configs(calib: Calibration, X) -> list:
    """The validated configs of the candidates ``X``: each made from the built base walker, checking what it
    changes (:func:`candidate_config`); where the base walker alone does not validate (the overrides
    complete it), each is built whole from its mapping."""
    try:
        base_cfg = config_mod.config_from_dict(calib.base)
    except ConfigError:
        return [config_mod.config_from_dict(candidate_dict(calib, calib.base, x)) for x in X]
    memo: dict = {}
    return [candidate_config(calib, calib.base, base_cfg, x, memo) for x in X]


def _per_candidate(calibs: list[Calibration], owners: list, results: list) -> dict:
    """The evaluated jobs gathered per (search, candidate): survival and outcome per mode, gait metrics,
    the pushed cases' survived fractions."""
    per: dict = {}
    for (i, c_i, m, q_i), r in zip(owners, results):
        spec = calibs[i].spec
        e = per.setdefault((i, c_i), {"t_survived": {}, "outcome": {}, "metrics": None, "push_frac": [],
                                      "metrics_by_mode": {}})
        if q_i is None:
            e["t_survived"][m] = r["t_survived"]
            e["outcome"][m] = r["outcome"]
            e["total_s"] = r["total_s"]
            if "metrics" in r:
                e["metrics_by_mode"][m] = r["metrics"]
                if m == "none":
                    e["metrics"] = r["metrics"]
        else:
            e["push_frac"].append(min(1.0, r["t_after_push"] / spec.push_horizon_s))
    return per


def _tell(calib, st: dict, asked: tuple, res: list, info: dict, wall: float, log) -> None:
    """Tell one search its generation's objectives; keep its best (and first accepted) candidate, its
    history row, and advance its curriculum when the best survived the whole horizon."""
    spec = calib.spec
    X, cfgs, horizon, modes = asked
    J = [objective(calib, r, modes) for r in res]
    st["es"].tell(X, J)
    ib = int(np.argmin(J))
    best_surv = min(res[ib]["t_survived"].values())
    gen = st["generation"] + 1
    b = st["best"]
    if b is None or horizon > b["horizon_s"] or (horizon == b["horizon_s"] and J[ib] < b["J"]):
        st["best"] = {"J": J[ib], "generation": gen, "horizon_s": horizon, "modes": list(modes),
                      "u": np.asarray(X[ib]).tolist(), "config": candidate_dict(calib, calib.base, X[ib]),
                      "result": res[ib]}
    row = {"generation": gen, "horizon_s": horizon, "n_modes": len(modes), "best_J": J[ib],
           "median_J": float(np.median(J)), "best_so_far_J": st["best"]["J"],
           "best_min_survival_s": best_surv,
           "median_survival_none_s": float(np.median([r["t_survived"]["none"] for r in res])),
           "wall_s": wall, "sim_s_per_wall_s": info["sim_s_per_wall_s"], "cases": info["cases"],
           **{k: round(info[k], 4) for k in ("ask_s", "prepare_s", "rollout_s", "metrics_s") if k in info}}
    st["history"].append(row)
    if spec.stop_on_accept:
        ok = [c_i for c_i in range(len(X))
              if accepted_candidate(spec, res[c_i], horizon == spec.horizons_s[-1], modes)]
        row["n_accepted"] = len(ok)
        if ok:
            ia = min(ok, key=lambda c_i: J[c_i])
            st["accepted"] = {"J": J[ia], "generation": gen, "horizon_s": horizon, "modes": list(modes),
                              "u": np.asarray(X[ia]).tolist(), "config": candidate_dict(calib, calib.base, X[ia]),
                              "result": res[ia],
                              "n_accepted_in_generation": len(ok)}
    log(f"seed {st['seed']} gen {gen:4d} horizon {horizon:5.1f}s modes {len(modes)}  best J {J[ib]:9.3f}  "
        f"median J {row['median_J']:9.3f}  best min-survival {best_surv:5.1f}s  "
        + (f"accepted {row['n_accepted']}/{len(X)}  " if spec.stop_on_accept else "")
        + f"{info['sim_s_per_wall_s']:.0f} sim-s/wall-s  wall {wall:.0f}s")
    if best_surv >= res[ib]["total_s"] and st["stage"] < len(spec.horizons_s) - 1:
        st["stage"] += 1
        log(f"  seed {st['seed']} curriculum: horizon -> {spec.horizons_s[st['stage']]} s")
    st["generation"] = gen
    st["wall_s"] = wall


def calibrate(calib_path: str | Path | list, out_dir: str | Path, resume: bool = False, log=None,
              seeds: list[int] | None = None, progress=None, bases: list | None = None) -> list[dict]:
    """Run (or resume) one search per spec (or base) and seed, all populations in one batched rollout per
    generation.

    ``calib_path``: one spec, or a list of specs (paths, or loaded :class:`Calibration`); ``bases``: walker configs, each searched with the one
    spec in place of its ``base_config``. The walkers of one batch share the compiled model (body,
    joints, sim) and the recording settings. Returns the best record of each search (spec or base
    first, then seed). Outputs: with one search in ``out_dir`` itself; with ``seeds`` in
    ``out_dir/seed-<k>/``; with several specs or bases in ``out_dir/<spec or base file stem>/`` (and
    ``.../seed-<k>/``).
    """
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    paths = [calib_path] if isinstance(calib_path, (str, Path)) else list(calib_path)
    if not paths:
        raise ConfigError("calibrate: no calibration spec given")
    if bases is not None:
        if len(paths) != 1 or not bases:
            raise ConfigError("--bases: give one calibration spec and at least one base walker")
        specs = [load_spec(paths[0], b) for b in bases]
        stems = [c.base_config.stem for c in specs]
    else:  # a loaded Calibration is taken as it is (bench's generation row shortens a shipped search)
        specs = [p if isinstance(p, Calibration) else load_spec(p) for p in paths]
        stems = [c.path.stem for c in specs]
    if len(set(stems)) != len(stems):
        raise ConfigError(f"{'--bases' if bases is not None else 'calibration specs'} {stems}: each search of one "
                          "batch needs its own file name (its output folder is named for it)")
    first = specs[0]
    for c in specs[1:]:  # the compiled model they share is checked by evaluate_jobs, before it simulates
        for f in ("record_last_s", "record_interval_s"):
            if getattr(c.spec, f) != getattr(first.spec, f):
                raise ConfigError(f"{c.path}: {f} = {getattr(c.spec, f)} differs from {first.path}'s "
                                  f"{getattr(first.spec, f)}: specs of one batch share their recording")
    out = outputs.prepare_dir(out_dir)
    multi = seeds is not None
    calibs, names, dirs, states = [], [], [], []
    for c, stem in zip(specs, stems):
        root = outputs.prepare_dir(out / stem) if len(specs) > 1 else out
        ks = seeds if multi else [c.spec.seed]
        ds = [outputs.prepare_dir(root / f"seed-{k}") if multi else root for k in ks]
        states += _load_states(c, ks, ds, resume, log)
        calibs += [c] * len(ks)
        names += [stem] * len(ks)
        dirs += ds
    w = search_walker(first)
    t_start = time.perf_counter() - max(st["wall_s"] for st in states)

    def searching(i):
        st = states[i]
        return st["generation"] < calibs[i].spec.max_generations and not (calibs[i].spec.stop_on_accept
                                                                          and st.get("accepted"))

    kept: dict = {}  # the generations' programs, by setup
    writer = _Writer()
    # The objects made so far (jax's, the compiled walker's, the programs') are left out of the collector's
    # passes: a full collection of them, set off by the objects a generation makes, took 0.15 s of an ask or a
    # prepare now and then. (Given back at the end.)
    gc.freeze()
    try:
        while any(searching(i) for i in range(len(states))):
            live = [i for i in range(len(states)) if searching(i)]
            t_ask = time.perf_counter()
            jobs, owners, asked = _ask(calibs, states, live)
            t_ask = time.perf_counter() - t_ask
            results, info = evaluate_jobs(w, jobs, first.spec.record_last_s, first.spec.record_interval_s,
                                          progress=progress, programs=kept, tracking=False, on_rollout=writer.release)
            info["ask_s"] = t_ask
            per = _per_candidate(calibs, owners, results)
            wall = time.perf_counter() - t_start
            writer.check()  # the last generation's outputs, written beside this one's rollout
            for i in live:
                st = states[i]
                _tell(calibs[i], st, asked[i], [per[(i, c_i)] for c_i in range(len(asked[i][0]))], info, wall,
                      log if len(specs) == 1 else (lambda msg, s=names[i]: log(f"{s}: {msg}")))
                writer.submit(_outputs_of(dirs[i], st, calibs[i]))
        writer.check()
    finally:
        writer.close()  # (after an interrupt too: the last finished generation's files are complete)
        gc.unfreeze()
        for prog in kept.values():
            prog.close(wait=False)
    return [st.get("accepted") or st["best"] for st in states]  # "accepted" only with stop_on_accept


def search_walker(calib: Calibration) -> walker.Walker:
    """The compiled walker a search's batches run on: its base with the start point's values (what every
    candidate shares: ``evaluate_jobs`` refuses a candidate that changes the compiled model)."""
    return walker.make_walker(config_mod.config_from_dict(candidate_dict(calib, calib.base, x0_of(calib, calib.base))))


def accepted_candidate(spec: CalibSpec, res: dict, last_horizon: bool, modes: tuple[str, ...]) -> bool:
    """Whether one evaluated candidate is accepted: the last horizon, all four modes counted and walked to
    the end (no fall, stall or instability), every :data:`GAIT_BARS` bar (with ``grf_x_bars`` also every
    :data:`GRF_X_BARS` bar) met in every mode, every ``[[push]]`` case survived its whole ``push_horizon_s``."""
    if not last_horizon or set(modes) != set(RESET_MODES):
        return False
    if any(res["outcome"].get(m) != "walking" for m in RESET_MODES):
        return False
    by_mode = res.get("metrics_by_mode", {})
    if not all(bars_met(gait_bars(by_mode.get(m), spec.grf_x_bars)) for m in RESET_MODES):
        return False
    return all(f >= 1.0 for f in res.get("push_frac", ()))


def walk_config(calib: Calibration, cand: dict) -> dict:
    """A candidate's config for ``walk``: the search-only overrides (e.g. the stall rule) undone."""
    d = copy.deepcopy(cand)
    for k in calib.spec.overrides:
        try:
            config_mod.set_dotted(d, k, config_mod.get_dotted(calib.base, k))
        except ConfigError:  # a key the base file leaves at its default
            pass
    return d


PLOT_EVERY_S = 30.0
"""``convergence.png`` is drawn after the first generation, then again once this much of the search's wall
time has passed since it was last drawn, and at the end (or acceptance): drawing it took about 0.3 s, a
third of a fast search's generation."""


class _Writer:
    """One thread that writes the searches' outputs, in order, while the next generation's rollout runs (writing
    them, and now and then drawing convergence.png, held up each generation's start). A write submitted waits
    for :meth:`release`, called as the next rollout starts: before it the main thread asks for the candidates and
    makes their batch, Python work a write beside it would slow by its own (one interpreter lock); during the
    rollout the main thread mostly waits for the device."""

    def __init__(self):
        import concurrent.futures
        import threading

        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="mjx-walker-calibrate-outputs")
        self._futures: list = []
        self._go = threading.Event()

    def submit(self, write) -> None:
        self._go.clear()
        self._futures.append(self._pool.submit(self._released, write))

    def _released(self, write):
        self._go.wait()
        return write()

    def release(self) -> None:
        """Let the writes submitted so far run."""
        self._go.set()

    def check(self) -> None:
        """Wait for the writes submitted so far (released), in order; the first write's error is raised here
        (those after it stay to be reported by :meth:`close`)."""
        self.release()
        while self._futures:
            self._futures.pop(0).result()

    def close(self) -> None:
        """Wait for the writes in flight (after an interrupt too); one that failed is reported as a warning
        (the search is ending on another error, or :meth:`check` raised it already)."""
        self.release()
        self._pool.shutdown(wait=True)
        for e in (f.exception() for f in self._futures):
            if e is not None:
                warnings.warn(f"a calibration output was not written: {type(e).__name__}: {e}", RuntimeWarning,
                              stacklevel=2)
        self._futures = []


def _outputs_of(out: Path, st: dict, calib: Calibration):
    """One search's outputs after a generation, as a call that writes them (:func:`_write_outputs`): what it
    writes is taken now (the search's state moves on while they are written)."""
    # (drawn first after the first generation of this state: the file of an earlier one may still be being written)
    plot = ("plot_wall_s" not in st or st["wall_s"] - st["plot_wall_s"] >= PLOT_EVERY_S
            or st["generation"] >= calib.spec.max_generations or st.get("accepted") is not None)
    if plot:
        st["plot_wall_s"] = st["wall_s"]
    blob = pickle.dumps(st)
    # the history's rows and the best and accepted records are not changed after their generation
    now = {"history": list(st["history"]), "best": st["best"], "accepted": st.get("accepted"), "seed": st["seed"]}
    return lambda: _write_outputs(out, now, calib, plot, blob)


def _write_outputs(out: Path, st: dict, calib: Calibration, plot: bool, blob: bytes) -> None:
    """history.csv, best.toml / .json (and accepted.*), convergence.png if ``plot``, then the search's state
    ``blob`` as state.pkl (last: a resume starts from a generation whose outputs are all written)."""
    hist = st["history"]
    with open(out / "history.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(dict.fromkeys(k for r in hist for k in r)))  # rows may gain keys
        wr.writeheader()
        wr.writerows(hist)
    def walker_files(name, rec, header):  # NAME.toml (a full walker config) and NAME.json (its record)
        (out / f"{name}.toml").write_text(header + config_mod.dumps_toml(walk_config(calib, rec["config"])))
        (out / f"{name}.json").write_text(json.dumps(jsonable({k: v for k, v in rec.items() if k != "config"}),
                                                     indent=2) + "\n")

    best = st["best"]
    src = f"{calib.path.name} from {calib.base_config.name}"  # the spec and the walker it started from (--bases)
    walker_files("best", best, f"# Found by `mjx-walker calibrate` ({src}, seed {st['seed']}), generation {best['generation']}, "
                               f"horizon {best['horizon_s']} s, J = {best['J']:.4f}.\n")
    acc = st.get("accepted")
    if acc is not None:
        walker_files("accepted", acc,
                     f"# Accepted by `mjx-walker calibrate` ({src}, seed {st['seed']}, stop_on_accept): generation "
                     f"{acc['generation']}, {acc['n_accepted_in_generation']} of the generation's candidates accepted, "
                     f"this one the lowest J = {acc['J']:.4f}; every mode walked {acc['horizon_s']} s after "
                     f"{calib.spec.settle_s} s of settling, every gait bar met in every mode.\n")
    if plot:
        try:  # now and then (history.csv holds every number), and at the end
            _plot_history(hist, out / "convergence.png")
        except ImportError:  # pragma: no cover - an image without matplotlib
            pass
    outputs.atomic_write(out / "state.pkl", lambda tmp: Path(tmp).write_bytes(blob))


GAIT_BARS = {"cycle_s": (0.95, 1.05), "duty_factor": (0.56, 0.62), "speed_m_s": (1.27, 1.57),
             "rms_hip": (0.0, 5.0), "rms_knee": (0.0, 5.0), "rms_ankle": (0.0, 5.0),
             "grf_first": (0.9, 1.4), "grf_second": (0.9, 1.4), "touchdowns_r": (0.999, 1.001),
             "touchdowns_l": (0.999, 1.001)}
"""The gait bars an accepted walker meets in every mode (the default meets them): cycle 1.0 s +-5 %,
duty 0.59 +-0.03, speed 1.42 +-0.15 m/s, joint RMS <= 5 deg, vertical GRF peaks 0.9-1.4 BW, one
touchdown per stride of each foot."""


GRF_X_BARS = {"grf_x_in_band": (0.8, 1.0), "grf_x_braking": (-0.28, -0.12), "grf_x_propulsion": (0.14, 0.30),
              "grf_x_brake_propel": (0.999, 1.001)}
"""The horizontal-GRF bars, a separate group (``grf_x_bars``; the shipped walkers were accepted without
them): the right foot's mean stance F_x inside Winter's normative mean +- 2 SD for >= 80 % of stance,
braking peak -0.20 +- 0.08 BW, propulsion peak +0.22 +- 0.08 BW (Winter's normative mean: -0.20 and
+0.22), one braking phase followed by one propulsive phase (``analysis.gait.horizontal_grf_stance``)."""


def bars_of(grf_x: bool = False) -> dict:
    """The bars a gait is held to: :data:`GAIT_BARS`, with ``grf_x`` also :data:`GRF_X_BARS`."""
    return {**GAIT_BARS, **GRF_X_BARS} if grf_x else dict(GAIT_BARS)


def gait_bars(m: dict | None, grf_x: bool = False) -> dict:
    """Each bar of :data:`GAIT_BARS` (with ``grf_x`` also :data:`GRF_X_BARS`) for one mode's metrics:
    {term: [value, passed]}."""
    terms = gait_terms(m)
    return {k: [terms[k], bool(np.isfinite(terms[k]) and lo <= terms[k] <= hi)]
            for k, (lo, hi) in bars_of(grf_x).items()}


def grf_x_bars(m: dict | None) -> dict:
    """Each bar of :data:`GRF_X_BARS` for one mode's metrics: {term: [value, passed]}."""
    return {k: v for k, v in gait_bars(m, grf_x=True).items() if k in GRF_X_BARS}


def bars_met(bars: dict) -> bool:
    """Whether every bar of one mode's :func:`gait_bars` is met."""
    return all(ok for _, ok in bars.values())


def check_modes(config_paths: list[str], seconds: float, settle_s: float, out_path: str | Path | None = None,
                log=None, progress=None, overrides: dict | None = None, count_grf_x_bars: bool = False) -> list[dict]:
    """All four reset modes of each config in one batched rollout (the ``walk`` protocol: settle without
    reset for ``settle_s``, switch the mode on, count ``seconds``); per-mode survival and gait metrics.
    ``overrides``: walker config values applied to every config (e.g. ``{"ground.mu": 0.8}``).

    Each result's ``accepted``: every mode walked and met every :data:`GAIT_BARS` bar. The horizontal-GRF
    bars (:data:`GRF_X_BARS`) are always reported beside it (``grf_x_bars`` per mode, ``grf_x_bars_ok``:
    met in every mode) and count toward ``accepted`` only with ``count_grf_x_bars=True``."""
    if out_path is not None:
        outputs.check_file_target(out_path)
    cfgs = [config_mod.load_config(p, overrides) for p in config_paths]
    w = walker.make_walker(cfgs[0])
    jobs = [Job(c, m, settle_s, seconds, metrics=True) for c in cfgs for m in RESET_MODES]
    for c in cfgs:
        steps_of("--settle", settle_s, c.sim.dt_s)
        steps_of("--seconds", seconds, c.sim.dt_s)
    res, info = evaluate_jobs(w, jobs, min(seconds, 20.0), cfgs[0].sim.record_interval_s, progress=progress)
    out = []
    for ci, (pth, c) in enumerate(zip(config_paths, cfgs)):
        rr = res[ci * 4:(ci + 1) * 4]
        bars = {m: gait_bars(r.get("metrics")) for m, r in zip(RESET_MODES, rr)}
        gx = {m: grf_x_bars(r.get("metrics")) for m, r in zip(RESET_MODES, rr)}
        gx_ok = all(bars_met(b) for b in gx.values())
        walked = all(r["outcome"] == "walking" for r in rr)
        out.append({"config": str(pth), "overrides": dict(overrides or {}), "seconds_counted": seconds, "settle_s": settle_s,
                    "accepted": bool(walked and all(bars_met(b) for b in bars.values())
                                     and (gx_ok or not count_grf_x_bars)),
                    "grf_x_bars_counted": bool(count_grf_x_bars), "grf_x_bars_ok": bool(gx_ok), "grf_x_bars": gx,
                    "walked_all_modes": walked, "bars": bars,
                    "device": str(jax.devices()[0]), "dtype": str(np.dtype(walker.native_dtype())),
                    "survived_s": {m: r["t_survived"] - settle_s for m, r in zip(RESET_MODES, rr)},
                    "outcome": {m: r["outcome"] for m, r in zip(RESET_MODES, rr)},
                    "metrics_by_mode": {m: r.get("metrics") for m, r in zip(RESET_MODES, rr)},
                    "sim_s_per_wall_s": info["sim_s_per_wall_s"]})
    if out_path is not None:
        Path(out_path).write_text(json.dumps(jsonable(out), indent=2) + "\n")
    return out


def ablation(base_path: str | Path, calibrated_path: str | Path, seconds: float, settle_s: float,
             out_path: str | Path | None = None, log=None, progress=None) -> list[dict]:
    """What each calibrated value changes: revert one value at a time to the base config's and measure
    time to fall in each reset mode (the ``walk`` protocol), all variants in one batched rollout.

    Both configs are validated in full first (a base with a missing or unknown key is an error).
    Values that a search parameter changes together (e.g. F-bar and L-bar of a gain-preserving pair,
    or a muscle group's strength) are reverted together: keys sharing a muscle group are grouped by
    their common ratio to the base.
    """
    if out_path is not None:
        outputs.check_file_target(out_path)
    base_cfg = config_mod.load_config(base_path)
    cal_cfg = config_mod.load_config(calibrated_path)
    base = config_mod.config_to_dict(base_cfg)
    cal = config_mod.config_to_dict(cal_cfg)

    def flat(d, p=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, p + k + ".")
            else:
                yield p + k, v

    fb, fc = dict(flat(base)), dict(flat(cal))
    changed = [k for k in fc if fc[k] != fb[k]]
    model = [k for k in changed if body.is_model_key(k)]
    if model:
        raise ConfigError(f"ablate: the configs differ in compiled-model keys ({', '.join(model)}); they cannot share "
                          "one batched rollout")
    groups: dict[str, list[str]] = {}
    for k in changed:
        if k.startswith("muscles.") and isinstance(fc[k], float) and fb[k]:
            label = f"muscles x{fc[k] / fb[k]:.4f}"  # keys scaled by one search factor move together
        else:
            label = k
        groups.setdefault(label, []).append(k)
    variants = [("calibrated", [])] + [(", ".join(v), v) for v in groups.values()] + [("base", changed)]
    cfgs = []
    for name, keys in variants:
        d = copy.deepcopy(cal)
        for k in keys:
            config_mod.set_dotted(d, k, fb[k])
        cfgs.append(config_mod.config_from_dict(d))
    for c in cfgs[:1]:
        steps_of("--settle", settle_s, c.sim.dt_s)
        steps_of("--seconds", seconds, c.sim.dt_s)
    w = walker.make_walker(cfgs[0])
    jobs = [Job(c, m, settle_s, seconds) for c in cfgs for m in RESET_MODES]
    res, _ = evaluate_jobs(w, jobs, 1.0, cfgs[0].sim.record_interval_s, progress=progress)
    rows = []
    for vi, (name, keys) in enumerate(variants):
        rr = res[vi * 4:(vi + 1) * 4]
        rows.append({"reverted": name, "values": {k: [fc[k], fb[k]] for k in keys},
                     "walked_s": {m: r["t_survived"] for m, r in zip(RESET_MODES, rr)},
                     "outcome": {m: r["outcome"] for m, r in zip(RESET_MODES, rr)}})
    if out_path is not None:
        Path(out_path).write_text(json.dumps(jsonable(rows), indent=2) + "\n")
    return rows
