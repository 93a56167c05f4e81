"""Batched calibration search (CMA-ES) for a stable, human-like gait in all four reset modes.

The parameters the paper does not fix (or fixes only partly) are searched within bounds given in a
calibration TOML (``configs/calibrate.toml``); each generation's whole population is one vmapped,
jitted rollout. Each candidate runs as 4 cases, one per reset mode: every case walks
``settle_s`` without reset, then its mode is switched on (phi_hat = phi) and the horizon is counted
from there. The ankle-gain statement of Sec. 3.2 is kept as a constraint: strength parameters of
the ankle muscles scale F-bar and L-bar together (``scale_pair``), which leaves kappa M^2 F / L-bar
unchanged while changing the torque capacity F M.

Objective (minimised), per candidate:
  J = w_survive * sum_modes (1 - t_survived / (settle + horizon)) (falls, stalls, instability)
    + sum_terms min(cap, ((value - target) / tolerance)^2)       (the 'none' case's steady gait)
Terms: speed, cycle time, duty factor, joint-angle RMS (hip, knee, ankle), vertical GRF peaks,
the largest horizontal GRF of the mean cycle, the vertical GRF's RMS against Winter's curve,
touchdowns per stride of each foot. A case that stalls (hip advances less than
``stall_min_progress_m`` in ``stall_window_s``) ends there: standing still is not walking.

Curriculum: the horizon grows through ``horizons_s`` once the generation's best candidate survives
the current horizon in every mode counted; reset modes other than 'none' enter the objective from
``modes_from_horizon_s`` on. Outputs in ``--out``: ``state.pkl`` (resumable), ``history.csv``,
``best.toml`` (a full walker config), ``best.json`` (its metrics), ``convergence.png``.
"""

from __future__ import annotations

import copy
import difflib
import csv
import dataclasses
import json
import math
import pickle
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import analysis, body, config as config_mod, model, rollout
from .analysis import jsonable
from .config import RESET_MODES, ConfigError

OBJECTIVE_TERMS = ("speed_m_s", "cycle_s", "duty_factor", "rms_hip", "rms_knee", "rms_ankle",
                   "grf_first", "grf_second", "grf_x_peak", "grf_rms_vertical", "touchdowns_r", "touchdowns_l")


@dataclasses.dataclass(frozen=True)
class SearchParam:
    """One searched coordinate, mapped from the unit interval.

    kind 'set': value = lo + u (hi - lo) written to every key;
    kind 'scale': factor = lo (hi / lo)^u multiplying every key's base value (log scale);
    kind 'scale_pair': as 'scale' (used for F-bar and L-bar together: gain-preserving).
    """

    name: str
    keys: tuple[str, ...]
    kind: str
    lo: float
    hi: float

    def value(self, u: float) -> float:
        u = min(1.0, max(0.0, float(u)))
        if self.kind == "set":
            return self.lo + u * (self.hi - self.lo)
        return self.lo * (self.hi / self.lo) ** u

    def unit(self, v: float) -> float:
        if self.kind == "set":
            return (v - self.lo) / (self.hi - self.lo)
        return math.log(v / self.lo) / math.log(self.hi / self.lo)


@dataclasses.dataclass(frozen=True)
class CalibSpec:
    base_config: Path
    seed: int
    population: int
    sigma0: float
    max_generations: int
    settle_s: float
    horizons_s: tuple[float, ...]
    modes_from_horizon_s: float
    record_last_s: float
    record_interval_s: float
    overrides: dict
    targets: dict
    tolerances: dict
    w_survive: float
    cap: float
    params: tuple[SearchParam, ...]


_TOP = {"base_config", "seed", "population", "sigma0", "max_generations", "settle_s", "horizons_s",
        "modes_from_horizon_s", "record_last_s", "record_interval_s", "overrides", "objective", "param"}


def _need(tbl, key, path, kind=float, lo=-math.inf, hi=math.inf):
    if key not in tbl:
        raise ConfigError(f"missing key '{path}{key}'")
    v = tbl[key]
    if kind in (int, float):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= v <= hi):
            raise ConfigError(f"{path}{key} = {v!r}: allowed range is [{lo}, {hi}]")
        return kind(v)
    return v


def load_spec(path: str | Path) -> CalibSpec:
    """Read and validate a calibration TOML."""
    path = Path(path)
    d = config_mod.load_dict(path)
    for k in d:
        if k not in _TOP:
            raise ConfigError(f"unknown key '{k}' in {path}; allowed: {', '.join(sorted(_TOP))}")
    base = (path.parent / _need(d, "base_config", "", str)).resolve()
    if not base.is_file():
        raise ConfigError(f"base_config = {d['base_config']!r}: file not found ({base})")
    obj = d.get("objective", {})
    targets = obj.get("targets", {})
    tols = obj.get("tolerances", {})
    terms = list(targets) + [t for t in tols if t not in targets]
    for t in terms:  # unknown names first: a typo is reported as a typo, not as a missing pair
        if t not in OBJECTIVE_TERMS:
            near = difflib.get_close_matches(t, OBJECTIVE_TERMS, n=1)
            raise ConfigError(f"objective term '{t}' unknown{'; did you mean ' + repr(near[0]) + '?' if near else ''}"
                              f" (known: {', '.join(OBJECTIVE_TERMS)})")
    for t in terms:
        if t not in targets or t not in tols:
            raise ConfigError(f"objective term '{t}': objective.targets and objective.tolerances must both give it")
        if not tols[t] > 0:
            raise ConfigError(f"objective.tolerances.{t} = {tols[t]}: must be > 0")
    params = []
    base_dict = config_mod.load_dict(base)
    for k in obj:
        if k not in ("w_survive", "cap", "targets", "tolerances"):
            raise ConfigError(f"unknown key 'objective.{k}'; allowed: w_survive, cap, targets, tolerances")
    for i, p in enumerate(d.get("param", [])):
        where = f"param[{i}]."
        for k in p:
            if k not in ("name", "key", "keys", "kind", "lo", "hi"):
                near = difflib.get_close_matches(k, ("name", "key", "keys", "kind", "lo", "hi"), n=1)
                raise ConfigError(f"unknown key '{where}{k}'{'; did you mean ' + repr(near[0]) + '?' if near else ''}")
        kind = _need(p, "kind", where, str)
        if kind not in ("set", "scale", "scale_pair"):
            raise ConfigError(f"{where}kind = {kind!r}: must be 'set', 'scale' or 'scale_pair'")
        lo, hi = _need(p, "lo", where), _need(p, "hi", where)
        if not lo < hi or (kind != "set" and lo <= 0):
            raise ConfigError(f"{where}lo, hi = {lo}, {hi}: need lo < hi (and lo > 0 for scales)")
        keys = tuple(p["keys"]) if "keys" in p else (_need(p, "key", where, str),)
        for k in keys:  # every key must exist in the base config, outside the compiled model
            config_mod.get_dotted(base_dict, k)
            if k.split(".")[0] in body.MODEL_SECTIONS:
                raise ConfigError(f"{where}key '{k}': [{k.split('.')[0]}] defines the compiled model and cannot be "
                                  f"searched (searchable: every section but {', '.join(body.MODEL_SECTIONS)})")
        params.append(SearchParam(name=p.get("name", keys[0]), keys=keys, kind=kind, lo=lo, hi=hi))
    if not params:
        raise ConfigError(f"{path}: no [[param]] to search")
    horizons = tuple(float(h) for h in _need(d, "horizons_s", "", list))
    if not horizons or any(h <= 0 for h in horizons) or list(horizons) != sorted(horizons):
        raise ConfigError(f"horizons_s = {horizons}: must be increasing positive seconds")
    return CalibSpec(
        base_config=base, seed=_need(d, "seed", "", int, 0, 2 ** 31), population=_need(d, "population", "", int, 4, 100000),
        sigma0=_need(d, "sigma0", "", float, 1e-3, 1.0), max_generations=_need(d, "max_generations", "", int, 1, 100000),
        settle_s=_need(d, "settle_s", "", float, 0, 600), horizons_s=horizons,
        modes_from_horizon_s=_need(d, "modes_from_horizon_s", "", float, 0, 1e4),
        record_last_s=_need(d, "record_last_s", "", float, 1, 600),
        record_interval_s=_need(d, "record_interval_s", "", float, 1e-4, 1),
        overrides=dict(d.get("overrides", {})), targets=dict(targets), tolerances=dict(tols),
        w_survive=float(obj.get("w_survive", 100.0)), cap=float(obj.get("cap", 25.0)), params=tuple(params))


def candidate_dict(spec: CalibSpec, base: dict, u: np.ndarray) -> dict:
    """The config mapping of one candidate (unit-cube coordinates ``u``)."""
    d = copy.deepcopy(base)
    for k, v in spec.overrides.items():
        config_mod.set_dotted(d, k, v)
    for prm, ui in zip(spec.params, u):
        v = prm.value(ui)
        for k in prm.keys:
            if prm.kind == "set":
                config_mod.set_dotted(d, k, v)
            else:
                config_mod.set_dotted(d, k, float(config_mod.get_dotted(d, k)) * v)
    return d


def x0_of(spec: CalibSpec, base: dict) -> np.ndarray:
    """Start of the search: the base config's values (scales at 1), kept off the bounds."""
    x = []
    for prm in spec.params:
        if prm.kind == "set":
            v = float(config_mod.get_dotted(base, prm.keys[0]))
        else:
            v = 1.0
        x.append(min(0.95, max(0.05, prm.unit(min(max(v, prm.lo), prm.hi)))))
    return np.asarray(x)


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack(xs)), *trees)


@dataclasses.dataclass(frozen=True)
class Compiled:
    """The batched walker functions for one compiled model and record shape (build once, reuse)."""

    walker: model.Walker
    key: tuple
    n_rec: int
    every: int
    init: object
    chunk: object


def compile_batch(cfg, record_interval_s: float) -> Compiled:
    """Jitted batched ``init_state`` and 1-s rollout chunk for every config sharing ``cfg``'s model."""
    w = model.make_walker(cfg)
    every = max(1, int(round(record_interval_s / w.dt)))
    n_rec = max(1, int(round(1.0 / (every * w.dt))))
    return Compiled(walker=w, key=body.model_key(cfg), n_rec=n_rec, every=every,
                    init=jax.jit(jax.vmap(lambda q: model.init_state(w, q))),
                    chunk=rollout.make_chunk(w, n_rec, every, batched=True, lean=True))


def evaluate(spec: CalibSpec, cfgs: list, horizon_s: float, modes: tuple[str, ...], log=None,
             all_metrics: bool = False, settle_s: float | None = None, compiled: Compiled | None = None):
    """Run every candidate config in every mode for settle + horizon; returns per-candidate results.

    Gait metrics are computed for the 'none' case of each candidate (``all_metrics``: every mode's).
    ``compiled`` (from :func:`compile_batch`) is reused across calls; all configs must share its model.
    """
    compiled = compiled or compile_batch(cfgs[0], spec.record_interval_s)
    for i, c in enumerate(cfgs):
        if body.model_key(c) != compiled.key:
            raise ConfigError(f"config {i} differs from the compiled model in [{'], ['.join(body.MODEL_SECTIONS)}]: "
                              "cases of one batch must share the body, joints and sim sections")
    w, n_rec, every, init, fn = compiled.walker, compiled.n_rec, compiled.every, compiled.init, compiled.chunk
    dt = w.dt
    # Settling (no reset) precedes the counted horizon only when reset modes are evaluated.
    if settle_s is None:
        settle_s = spec.settle_s if modes != ("none",) else 0.0
    settle_steps = int(round(settle_s / dt))
    plist = []
    for c in cfgs:
        for mode in modes:
            plist.append(model.params_from_config(c, reset=mode, reset_start_s=settle_s, xp=np))
    p = _stack(plist)
    s = init(p)
    snap = jax.vmap(rollout.Snapshot.of)(s)
    chunk_steps = n_rec * every
    total = settle_s + horizon_s
    n_chunks = int(math.ceil(round(total / dt) / chunk_steps))
    rec_from = max(0, n_chunks - int(math.ceil(spec.record_last_s / (chunk_steps * dt))))
    n_modes = len(modes)
    rec_idx = (np.arange(len(plist)) if all_metrics  # the cases whose records come back to the host
               else np.arange(len(cfgs)) * n_modes + modes.index("none"))
    recs = []
    t0 = time.perf_counter()
    chunks_run = 0
    for k in range(n_chunks):
        s, snap, rec = fn(p, s, snap)
        chunks_run += 1
        if k >= rec_from:
            recs.append(jax.device_get(jax.tree_util.tree_map(lambda a: a[rec_idx], rec)))
        if log is not None and (k + 1) % 10 == 0:
            done = int(jnp.sum(s.outcome != model.Outcome.WALKING))
            wall = time.perf_counter() - t0
            log(f"    chunk {k + 1}/{n_chunks}: {done}/{len(plist)} cases ended, "
                f"{(k + 1) * chunk_steps * dt * len(plist) / wall:.0f} sim-s/wall-s")
        if bool(jnp.all(s.outcome != model.Outcome.WALKING)):
            break
    sim_wall = time.perf_counter() - t0
    outcome = np.asarray(s.outcome).reshape(len(cfgs), n_modes)
    ostep = np.asarray(s.outcome_step).reshape(len(cfgs), n_modes)
    end_step = chunks_run * chunk_steps
    # Survival is counted from t = 0 (settling included), so a candidate that falls while settling
    # still ranks by how long it walked.
    t_surv = np.where(outcome == model.Outcome.WALKING, total, np.clip(ostep * dt, 0.0, total))
    records = {f.name: np.concatenate([np.asarray(getattr(r, f.name)) for r in recs], axis=1)
               for f in dataclasses.fields(rollout.Record)} if recs else None
    def metrics_of(row, cfg, mode):
        if records is None:
            return None
        m = analysis.gait_metrics(cfg, w, {k: v[row] for k, v in records.items()}, mode, start_step=settle_steps)
        m.pop("events", None)
        return m

    results = []
    for i, c in enumerate(cfgs):
        res = {"t_survived": {m: float(t_surv[i, j]) for j, m in enumerate(modes)}, "total_s": total,
               "outcome": {m: model.Outcome(int(outcome[i, j])).name.lower() for j, m in enumerate(modes)},
               "metrics": metrics_of(i * n_modes + modes.index("none") if all_metrics else i, c, "none")}
        if all_metrics:
            res["metrics_by_mode"] = {m: metrics_of(i * n_modes + j, c, m) for j, m in enumerate(modes)}
        results.append(res)
    info = {"cases": len(plist), "sim_wall_s": sim_wall, "sim_s_per_wall_s": end_step * dt * len(plist) / sim_wall}
    return results, info


def gait_terms(m: dict | None) -> dict[str, float]:
    """The objective's gait quantities from a metrics dict (NaN where not measurable)."""
    nan = float("nan")
    if m is None:
        return {t: nan for t in OBJECTIVE_TERMS}
    g = m.get("grf_peaks_bw", {})
    rms = m.get("rms_deg", {})
    return {"speed_m_s": m.get("speed_m_s", nan), "cycle_s": m.get("cycle_s", nan),
            "duty_factor": m.get("duty_factor", nan), "rms_hip": rms.get("hip", nan),
            "rms_knee": rms.get("knee", nan), "rms_ankle": rms.get("ankle", nan),
            "grf_first": g.get("first", nan), "grf_second": g.get("second", nan),
            "grf_x_peak": m.get("grf_x_peak_bw", nan),
            "grf_rms_vertical": m.get("grf_rms_bw", {}).get("vertical", nan),
            "touchdowns_r": m.get("touchdowns_per_stride", nan),
            "touchdowns_l": m.get("left_touchdowns_per_stride", nan)}


def objective(spec: CalibSpec, res: dict, modes_counted: tuple[str, ...]) -> float:
    """J of one candidate (see module docstring); lower is better."""
    surv = sum(1.0 - res["t_survived"][m] / res["total_s"] for m in modes_counted)
    J = spec.w_survive * surv
    terms = gait_terms(res["metrics"])
    for t in spec.targets:
        v = terms[t]
        if not np.isfinite(v):
            J += spec.cap
        else:
            J += min(spec.cap, ((v - spec.targets[t]) / spec.tolerances[t]) ** 2)
    return float(J)


def _plot_history(hist: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = [h["generation"] for h in hist]
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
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
    plt.close(fig)


def calibrate(calib_path: str | Path, out_dir: str | Path, resume: bool = False, log=None) -> dict:
    """Run (or resume) the search; returns the best candidate's record."""
    import cma

    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    spec = load_spec(calib_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = config_mod.load_dict(spec.base_config)
    state_file = out / "state.pkl"
    if resume and state_file.is_file():
        st = pickle.loads(state_file.read_bytes())
        log(f"resumed at generation {st['generation']} (horizon {spec.horizons_s[st['stage']]} s)")
    else:
        if state_file.is_file() and not resume:
            raise ConfigError(f"{state_file} exists: pass --resume to continue it, or choose a new --out")
        es = cma.CMAEvolutionStrategy(x0_of(spec, base), spec.sigma0,
                                      {"bounds": [0.0, 1.0], "popsize": spec.population, "seed": spec.seed,
                                       "verbose": -9})
        st = {"es": es, "generation": 0, "stage": 0, "best": None, "history": [], "wall_s": 0.0}
    t_start = time.perf_counter() - st["wall_s"]
    compiled = None
    while st["generation"] < spec.max_generations:
        es = st["es"]
        horizon = spec.horizons_s[st["stage"]]
        modes = RESET_MODES if horizon >= spec.modes_from_horizon_s else ("none",)
        X = es.ask()
        dicts = [candidate_dict(spec, base, x) for x in X]
        cfgs = [config_mod.config_from_dict(d) for d in dicts]
        if compiled is None:  # search keys never touch the model sections: one compile serves all
            compiled = compile_batch(cfgs[0], spec.record_interval_s)
        results, info = evaluate(spec, cfgs, horizon, modes, log=log, compiled=compiled)
        J = [objective(spec, r, modes) for r in results]
        es.tell(X, J)
        ib = int(np.argmin(J))
        best_surv = min(results[ib]["t_survived"].values())
        gen = st["generation"] + 1
        b = st["best"]
        if b is None or horizon > b["horizon_s"] or (horizon == b["horizon_s"] and J[ib] < b["J"]):
            st["best"] = {"J": J[ib], "generation": gen, "horizon_s": horizon, "modes": list(modes),
                          "u": np.asarray(X[ib]).tolist(), "config": dicts[ib], "result": results[ib]}
        wall = time.perf_counter() - t_start
        row = {"generation": gen, "horizon_s": horizon, "n_modes": len(modes), "best_J": J[ib],
               "median_J": float(np.median(J)), "best_so_far_J": st["best"]["J"],
               "best_min_survival_s": best_surv,
               "median_survival_none_s": float(np.median([r["t_survived"]["none"] for r in results])),
               "wall_s": wall, "sim_s_per_wall_s": info["sim_s_per_wall_s"], "cases": info["cases"]}
        st["history"].append(row)
        log(f"gen {gen:4d} horizon {horizon:5.1f}s modes {len(modes)}  best J {J[ib]:9.3f}  median J "
            f"{row['median_J']:9.3f}  best min-survival {best_surv:5.1f}s  median survival(none) "
            f"{row['median_survival_none_s']:5.1f}s  {info['sim_s_per_wall_s']:.0f} sim-s/wall-s  wall {wall:.0f}s")
        if best_surv >= results[ib]["total_s"] and st["stage"] < len(spec.horizons_s) - 1:
            st["stage"] += 1
            log(f"  curriculum: horizon -> {spec.horizons_s[st['stage']]} s")
        st["generation"] = gen
        st["wall_s"] = wall
        _write_outputs(out, st, spec)
        state_file.write_bytes(pickle.dumps(st))
    return st["best"]


def walk_config(spec: CalibSpec, cand: dict) -> dict:
    """A candidate's config for ``walk``: the search-only overrides (e.g. the stall rule) undone."""
    d = copy.deepcopy(cand)
    base = config_mod.load_dict(spec.base_config)
    for k in spec.overrides:
        config_mod.set_dotted(d, k, config_mod.get_dotted(base, k))
    return d


def _write_outputs(out: Path, st: dict, spec: CalibSpec) -> None:
    hist = st["history"]
    with open(out / "history.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(hist[0]))
        wr.writeheader()
        wr.writerows(hist)
    best = st["best"]
    header = (f"# Found by `mjx-walker calibrate` (seed {spec.seed}), generation {best['generation']}, "
              f"horizon {best['horizon_s']} s, J = {best['J']:.4f}.\n")
    (out / "best.toml").write_text(header + config_mod.dumps_toml(walk_config(spec, best["config"])))
    (out / "best.json").write_text(json.dumps(jsonable({k: v for k, v in best.items() if k != "config"}),
                                              indent=2) + "\n")
    try:
        _plot_history(hist, out / "convergence.png")
    except ImportError:  # an image without matplotlib: history.csv still holds every number
        pass


def _protocol_spec(cfgs: list, seconds: float, settle_s: float, record_last_s: float) -> CalibSpec:
    """A spec for plain evaluations (no search): the ``walk`` protocol of settle + counted seconds."""
    return CalibSpec(base_config=Path("."), seed=0, population=len(cfgs), sigma0=0.1, max_generations=1,
                     settle_s=settle_s, horizons_s=(seconds,), modes_from_horizon_s=0.0,
                     record_last_s=record_last_s, record_interval_s=cfgs[0].sim.record_interval_s,
                     overrides={}, targets={}, tolerances={}, w_survive=0.0, cap=0.0, params=())


def check_modes(config_paths: list[str], seconds: float, settle_s: float, out_path: str | Path | None = None,
                log=None) -> list[dict]:
    """All four reset modes of each config in one batched rollout (the ``walk`` protocol: settle without
    reset for ``settle_s``, switch the mode on, count ``seconds``); per-mode survival and gait metrics."""
    cfgs = [config_mod.load_config(p) for p in config_paths]
    spec = _protocol_spec(cfgs, seconds, settle_s, record_last_s=min(seconds, 20.0))
    results, info = evaluate(spec, cfgs, seconds, RESET_MODES, log=log, all_metrics=True, settle_s=settle_s)
    out = [{"config": str(p), "seconds_counted": seconds, "settle_s": settle_s, "device": str(jax.devices()[0]),
            "dtype": str(jnp.zeros(()).dtype), "survived_s": {m: r["t_survived"][m] - settle_s for m in RESET_MODES},
            "outcome": r["outcome"], "metrics_by_mode": r["metrics_by_mode"], "sim_s_per_wall_s": info["sim_s_per_wall_s"]}
           for p, r in zip(config_paths, results)]
    if out_path is not None:
        Path(out_path).write_text(json.dumps(jsonable(out), indent=2) + "\n")
    return out


def ablation(base_path: str | Path, calibrated_path: str | Path, seconds: float, settle_s: float,
             out_path: str | Path | None = None, log=None) -> list[dict]:
    """What each calibrated value changes: revert one value at a time to the base config's and measure
    time to fall in each reset mode (the ``walk`` protocol), all variants in one batched rollout.

    Values that a search parameter changes together (e.g. F-bar and L-bar of a gain-preserving pair,
    or a muscle group's strength) are reverted together: keys sharing a muscle group are grouped by
    their common ratio to the base.
    """
    base = config_mod.load_dict(base_path)
    cal = config_mod.load_dict(calibrated_path)

    def flat(d, p=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, p + k + ".")
            else:
                yield p + k, v

    fb, fc = dict(flat(base)), dict(flat(cal))
    changed = [k for k in fc if fc[k] != fb.get(k)]
    groups: dict[str, list[str]] = {}
    for k in changed:
        if k.startswith("muscles.") and isinstance(fc[k], float) and fb[k]:
            label = f"muscles x{fc[k] / fb[k]:.4f}"  # keys scaled by one search factor move together
        else:
            label = k
        groups.setdefault(label, []).append(k)
    variants = [("calibrated", [])] + [(", ".join(v), v) for v in groups.values()] + [("base", changed)]
    cfgs, names = [], []
    for name, keys in variants:
        d = copy.deepcopy(cal)
        for k in keys:
            config_mod.set_dotted(d, k, fb[k])
        cfgs.append(config_mod.config_from_dict(d))
        names.append(name)
    spec = _protocol_spec(cfgs, seconds, settle_s, record_last_s=min(seconds, 10.0))
    results, _ = evaluate(spec, cfgs, seconds, RESET_MODES, log=log, settle_s=settle_s)
    rows = []
    for name, (label, keys), r in zip(names, variants, results):
        rows.append({"reverted": name, "values": {k: [fc[k], fb[k]] for k in keys},
                     "walked_s": {m: r["t_survived"][m] for m in RESET_MODES}, "outcome": r["outcome"]})
    if out_path is not None:
        Path(out_path).write_text(json.dumps(jsonable(rows), indent=2) + "\n")
    return rows
