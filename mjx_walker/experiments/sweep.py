"""Push-robustness sweeps (paper Sec. 4.2, Fig. 5): sweep files, cases, one batched rollout, results.

A sweep file (``sweeps/*.toml``, validated like a walker config) names walker configs, reset modes,
push timings (% of the mode's own steady gait cycle after a right heel contact), push magnitudes
(N: + forward, - backward), the push duration and the horizon (30 s after the push begins), and
optionally ``[[axis]]`` tables over any numeric walker parameter. :func:`run`:

1. builds one walker variant per (config, parameter values) and checks they share a compiled model;
2. computes every (variant, mode) steady state in one batched rollout (:mod:`mjx_walker.steady`),
   saved as ``steady.npz`` in the run directory;
3. makes the cases -- every (variant, mode, timing, magnitude[, push parameter]) plus one unpushed
   control per (variant, mode) -- each starting from its steady state, and runs them all in one
   batched rollout (:func:`mjx_walker.engine.rollout`: compaction, checkpoints, progress);
4. writes ``results.nc`` (:mod:`mjx_walker.results`), ``boundaries.csv`` and ``fig5.png``.

Interrupted (Ctrl-C, SIGTERM), a run saves ``checkpoint.npz``; ``run(..., resume=True)`` continues
from it and writes the same result arrays as an uninterrupted run. A finished run is never
recomputed. The Python API: ``spec = load(path); ds = run(spec, out_dir)``. ``run(..., shard=(K, N))``
runs shard K of N of the cases (several hosts: :mod:`mjx_walker.experiments.shards` merges them).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import importlib
import itertools
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjx_walker import __version__
from mjx_walker.model import body
from mjx_walker.experiments import bisect as boundary
from mjx_walker.config import walker_config as config_mod
from mjx_walker import engine
from mjx_walker.config import outputs
from mjx_walker.engine import program_store, progress
from mjx_walker.config import schema
from mjx_walker.engine import steady as steady_mod
from mjx_walker.model import walker
from mjx_walker.config.walker_config import RESET_MODES, ConfigError, WalkerConfig, steps_of
from mjx_walker.config.schema import choice, flag, grid, integer, mapping, names, number, table, tables, text, texts

MAX_CASES = 20_000_000
PUSH_AXES = ("push.duration_s",)
"""Axis keys that change the push, not the walker (no steady state of their own)."""
FIXED_BY_SWEEP = ("push.force_N", "push.onset_s")
"""Keys the sweep sets per case itself (magnitude_N, timing_pct)."""
CONTACT_WINDOW_S = 5.0
"""Right-foot contact times are reported for this long after the push onset (Fig. 6)."""


@dataclasses.dataclass(frozen=True)
class AxisSpec:
    """One ``[[axis]]``: a numeric walker parameter and its values."""

    key: str = text("dotted walker config key, e.g. controller.kappa")
    values: tuple = grid(-1e12, 1e12, "", "a list or { start, stop, step }")

    def validate(self, path: str) -> None:
        where = f"{path}.key" if path else "key"
        if self.key in FIXED_BY_SWEEP:
            raise ConfigError(f"{where} = '{self.key}': the sweep sets it per case (use magnitude_N / timing_pct)")
        if body.is_model_key(self.key):
            raise ConfigError(f"{where} = '{self.key}': it defines the compiled model ({body.MODEL_TEXT}), so it "
                              "cannot vary inside one batched rollout; run one sweep per value")
        meta = config_mod.field_spec(self.key)
        if meta.get("kind") not in ("number", "integer"):
            raise ConfigError(f"{where} = '{self.key}': not a numeric parameter")
        for i, v in enumerate(self.values):
            schema.check_value(f"{path}.values[{i}] ({self.key})", v, meta)


@dataclasses.dataclass(frozen=True)
class VariantSpec:
    """One ``[[variant]]``: a named set of walker values on top of every config (a walker of its own,
    with its own steady states), and optionally a scale of the push magnitudes (equal-impulse studies)."""

    name: str = text("label of this walker in results and figures")
    overrides: dict = mapping("dotted walker keys and values", default={})
    magnitude_scale: float = number(0, 1000, "", "push force = magnitude_N x this (results keep magnitude_N)",
                                    lo_open=True, default=1.0)

    def validate(self, path: str) -> None:
        for k, v in self.overrides.items():
            if k in FIXED_BY_SWEEP:
                raise ConfigError(f"{path}.overrides.\"{k}\": the sweep sets it per case")
            if body.is_model_key(k):
                raise ConfigError(f"{path}.overrides.\"{k}\": it defines the compiled model, shared by all walkers "
                                  "of a sweep; set it in [overrides] instead")
            schema.check_value(f"{path}.overrides.\"{k}\"", v, config_mod.field_spec(k))


@dataclasses.dataclass(frozen=True)
class RecoverySpec:
    """When a pushed walker counts as recovered (for its phase shift)."""

    strides: int = integer(2, 3, "", "last strides that must match the steady cycle", default=3)
    tolerance_pct: float = number(0, 100, "%", "allowed deviation of each from the steady cycle", lo_open=True,
                                  default=1.0)


@dataclasses.dataclass(frozen=True)
class EngineSpec:
    """How the batch is stepped (results do not depend on these, only speed; ``accept_on_orbit``
    trades the full horizon for a check that the survivor is back on the unperturbed gait)."""

    chunk_s: float = number(0.001, 10, "s", "simulated time per jitted call", default=0.5)
    compact: bool = flag("gather running cases into smaller batches as cases end", default=True)
    checkpoint_s: float = number(1, 86400, "s", "wall time between checkpoints", default=30.0)
    unroll: int = integer(1, 64, "", "steps per iteration of the device loop", default=1)
    accept_on_orbit: bool = flag("end a survivor early once it is back on the unperturbed gait ([acceptance])",
                                 default=False)
    precompile: bool = flag("compile every batch size the sweep's rollout can reach at the start, side by side "
                            "in threads and while the steady states run (on the sweep's first compile "
                            "the wait is the longest compile, not their sum)", default=True)
    writer: str = choice(("auto", "process", "inline"),
                         "where results.nc, boundaries.csv and fig5.png are written: a writer process started "
                         "with the sweep (io.writer: its imports off the sweep's process), this one, or auto: "
                         "the process where the sweep runs on a GPU (a bisecting sweep writes its own)",
                         default="auto")


SWITCH_INTERVAL_MS = 0.2
"""Python's thread switch interval while a sweep runs (ms; Python's default is 5 ms). The lowering and
import threads beside the device's work hold the GIL that long at a time, and each chunk's bookkeeping
waits for it several times: at 5 ms a 0.10 s chunk took 0.18-0.45 s inside a sweep (H100, the fast fig5)."""


@contextlib.contextmanager
def _switch_interval(ms: float):
    """Python's thread switch interval set to ``ms`` (0: unchanged) for the block, then restored."""
    old = sys.getswitchinterval()
    if ms > 0:
        sys.setswitchinterval(ms / 1000.0)
    try:
        yield
    finally:
        sys.setswitchinterval(old)


@dataclasses.dataclass(frozen=True)
class AcceptanceSpec:
    """Early acceptance (``engine.accept_on_orbit``): ``after_contact_s`` after each right heel contact
    after the push, a case whose state is within these of the unperturbed gait's state as long after its
    own heel contact, for ``strides`` strides in a row, is accepted as survived without walking out the
    horizon."""

    strides: int = integer(1, 100, "", "consecutive right heel contacts on the orbit", default=3)
    position: float = number(0, 1, "m or rad", "largest |q - q_orbit| (all of qpos but x)", lo_open=True,
                             default=0.01)
    velocity: float = number(0, 10, "m/s or rad/s", "largest |qdot - qdot_orbit|", lo_open=True, default=0.1)
    phase: float = number(0, 3.2, "rad", "largest phase difference", lo_open=True, default=0.01)
    after_contact_s: float = number(0, 0.5, "s", "the states are compared this long after each right heel "
                                    "contact, against the orbit from one step before to one after (0: just after "
                                    "the contact, against that state alone). At the impact one step more or less "
                                    "before the contact is detected changes joint velocities by about 2 rad/s "
                                    "(seen at dt 1 ms in the off and both modes)", default=0.25)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A sweep file (see README, "Sweeps")."""

    config: tuple = names("walker config names (e.g. 'default', 'ensemble/w01') or paths")
    modes: tuple = texts("reset modes", choices=RESET_MODES)
    timing_pct: tuple = grid(0, 100, "%", "push onset after a right heel contact, % of the mode's steady cycle")
    magnitude_N: tuple = grid(-10000, 10000, "N", "push force, + forward, - backward")
    duration_s: float = number(0, 10, "s", "push duration (paper: 0.1 s)", lo_open=True, default=0.1)
    horizon_s: float = number(0, 3600, "s", "a case survives if it walks this long after the push begins",
                              lo_open=True, default=30.0)
    method: str = choice(("grid", "bisect"), "grid: every case of the grid; bisect: the grid, then each limit "
                         "refined by multisection ([bisect])", default="grid")
    title: str = text("free text shown in figures", default="")
    steady: steady_mod.SteadySpec = table(default=steady_mod.SteadySpec())
    recovery: RecoverySpec = table(default=RecoverySpec())
    engine: EngineSpec = table(default=EngineSpec())
    acceptance: AcceptanceSpec = table(default=AcceptanceSpec())
    bisect: boundary.BisectSpec = table(default=boundary.BisectSpec())
    overrides: dict = mapping("walker config values for every case, e.g. \"outcome.stall_window_s\" = 2.0",
                              default={})
    axis: tuple[AxisSpec, ...] = tables("extra parameter axes", max_len=8, default=())
    variant: tuple[VariantSpec, ...] = tables("named walker variants (each a walker on top of every config)",
                                              max_len=1000, default=())

    def validate(self, path: str) -> None:
        vnames = [v.name for v in self.variant]
        for n in vnames:
            if vnames.count(n) > 1:
                raise ConfigError(f"variant: the name '{n}' is given twice")
        if any(t >= 100 for t in self.timing_pct):
            raise ConfigError(f"timing_pct = {list(self.timing_pct)}: each must be below 100 % (100 % is the next "
                              "heel contact, i.e. 0 %)")
        keys = [a.key for a in self.axis]
        for k in keys:
            if keys.count(k) > 1:
                raise ConfigError(f"axis: '{k}' is given twice")
        for k, v in self.overrides.items():
            if k in FIXED_BY_SWEEP:
                raise ConfigError(f"overrides.\"{k}\": the sweep sets it per case")
            if k in keys:
                raise ConfigError(f"overrides.\"{k}\": also an [[axis]] key; give it in one place")
            meta = config_mod.field_spec(k)
            schema.check_value(f"overrides.\"{k}\"", v, meta)


@dataclasses.dataclass
class Sweep:
    """A loaded, resolved sweep: the spec, its walker variants and the compiled walker they share."""

    spec: SweepSpec
    source: str
    """The sweep file's text (with the command line's ``--set`` lines appended as comments)."""
    path: Path | None
    config_paths: tuple[Path, ...]
    config_dicts: tuple[dict, ...]
    axes: tuple[AxisSpec, ...]
    """Axes over walker parameters (each variant has its own steady state)."""
    push_axes: tuple[AxisSpec, ...]
    variants: list[WalkerConfig]
    """One per (config, walker-axis values), config-major then axes in order."""
    variant_index: list[tuple]
    dt: float
    labels: tuple[str, ...] = ()
    """The ``config`` coordinate: one walker per config x [[variant]]."""
    magnitude_scale: tuple[float, ...] = ()
    """Per walker (``labels``), the push-force scale of its variant."""
    durations: tuple[float, ...] = ()
    """Per walker, the push duration: its variant's ``push.duration_s`` if it sets one, else ``duration_s``."""

    @property
    def n_walkers(self) -> int:
        return len(self.labels)

    @property
    def dims(self) -> tuple[str, ...]:
        return ("config",) + tuple(a.key for a in self.axes) + ("mode", "timing_pct", "magnitude_N") + \
            tuple(a.key for a in self.push_axes)

    @property
    def shape(self) -> tuple[int, ...]:
        s = self.spec
        return (self.n_walkers,) + tuple(len(a.values) for a in self.axes) + \
            (len(s.modes), len(s.timing_pct), len(s.magnitude_N)) + tuple(len(a.values) for a in self.push_axes)

    @property
    def n_cases(self) -> int:
        return int(np.prod(self.shape))

    def config_names(self) -> list[str]:
        return list(self.labels)


def _split_set(items) -> tuple[dict, dict]:
    """``--set`` items: sweep-file keys (top level or table.key) and walker config overrides."""
    sweep_keys, walker_keys = {}, {}
    top = {f.name for f in dataclasses.fields(SweepSpec)}
    for item in items or ():
        k, v = item if isinstance(item, tuple) else config_mod.parse_override(item)
        (sweep_keys if k.split(".")[0] in top else walker_keys)[k] = v
    return sweep_keys, walker_keys


def _read(path, text_) -> tuple[dict, str, Path | None, Path]:
    """The sweep file's table, its text, its path (None for ``text_``) and the folder its config
    names are resolved from."""
    if text_ is None:
        p = resolve_sweep(path)
        return schema.read_toml(p, "sweep"), p.read_text(encoding="utf-8"), p, p.parent
    return schema.parse_toml(text_, "<sweep>", "sweep"), text_, None, Path.cwd()


def _apply_sets(raw: dict, sweep_set: dict, walker_set: dict) -> dict:
    """A copy of the sweep file's table with the command line's ``--set`` keys in it."""
    raw = copy.deepcopy(raw)
    for k, v in sweep_set.items():
        node, parts = raw, k.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {k}: '{part}' is not a table in the sweep file")
        node[parts[-1]] = v
    if walker_set:
        ov = raw.setdefault("overrides", {})
        if not isinstance(ov, dict):
            raise ConfigError("overrides must be a table")
        ov.update(walker_set)
    return raw


def _walkers(spec: SweepSpec, cpaths: tuple[Path, ...]):
    """One walker config dict per config x ``[[variant]]`` (the sweep's and the variant's overrides
    applied, each validated), with its label, push-magnitude scale and push duration."""
    walkers_variants = spec.variant or (VariantSpec(name=""),)
    dicts, labels, scales, durs = [], [], [], []
    for ci, cp in enumerate(cpaths):
        for vs in walkers_variants:
            d = config_mod.load_dict(cp)
            for k, v in {**spec.overrides, **vs.overrides}.items():
                config_mod.set_dotted(d, k, v)
            try:
                config_mod.config_from_dict(d)
            except ConfigError as exc:
                raise ConfigError(f"config {cp}{' variant ' + vs.name if vs.name else ''}: {exc}") from None
            dicts.append(d)
            cname = str(spec.config[ci])
            labels.append(vs.name if (vs.name and len(cpaths) == 1) else
                          (f"{cname}:{vs.name}" if vs.name else cname))
            scales.append(vs.magnitude_scale)
            durs.append(float(vs.overrides.get("push.duration_s", spec.duration_s)))
    return dicts, labels, scales, durs


def _variants(dicts: list[dict], labels: list[str], axes: tuple[AxisSpec, ...]):
    """Every walker (config dict) at every combination of the walker-parameter axes' values, config-major,
    with its index (walker, axis value indices); they must share one compiled model."""
    variants, index = [], []
    for ci, d in enumerate(dicts):
        for combo in itertools.product(*[range(len(a.values)) for a in axes]):
            dv = copy.deepcopy(d)
            for a, j in zip(axes, combo):
                config_mod.set_dotted(dv, a.key, a.values[j])
            try:
                cfg = config_mod.config_from_dict(dv)
            except ConfigError as exc:
                vals = ", ".join(f"{a.key} = {a.values[j]:g}" for a, j in zip(axes, combo))
                raise ConfigError(f"walker {labels[ci]} with {vals}: {exc}") from None
            variants.append(cfg)
            index.append((ci,) + combo)
    key0 = body.model_key(variants[0])
    for cfg, (ci, *_rest) in zip(variants, index):
        diff = body.model_differences(cfg, key0)
        if diff:
            raise ConfigError(f"walker {labels[ci]} differs from {labels[0]} in {', '.join(diff)}: the configs of one "
                              "sweep must share one compiled model")
    return variants, index


def _check_steps(sw: Sweep) -> None:
    """Every duration of the sweep is a whole number of steps (and a push lasts more than 0 s); the
    sweep is not too large."""
    spec, dt = sw.spec, sw.dt
    steps_of("horizon_s", spec.horizon_s, dt, allow_zero=False)
    steps_of("duration_s", spec.duration_s, dt, allow_zero=False)
    steps_of("acceptance.after_contact_s", spec.acceptance.after_contact_s, dt)
    for a in sw.push_axes:
        for i, v in enumerate(a.values):
            if v <= 0:
                raise ConfigError(f"axis '{a.key}' values[{i}] = {v}: a push lasts more than 0 s")
            steps_of(f"axis '{a.key}' values[{i}]", v, dt, allow_zero=False)
    for i, d in enumerate(sw.durations):
        steps_of(f"push duration of walker {sw.labels[i]}", d, dt, allow_zero=False)
    if sw.n_cases > MAX_CASES:
        raise ConfigError(f"the sweep has {sw.n_cases} cases: more than {MAX_CASES}; split it")


def load(path: str | Path | None = None, overrides=(), text_: str | None = None) -> Sweep:
    """Load and validate a sweep file (``path``, or TOML text ``text_``), resolving its walker configs.

    ``overrides``: ``"key=value"`` strings (or (key, value) pairs): a sweep-file key (``horizon_s``,
    ``steady.settle_s``) sets that key; any other key is a walker config override for every case.
    Every error is a :class:`ConfigError` naming the field, raised before anything is simulated.
    """
    raw, src, p, base_dir = _read(path, text_)
    sweep_set, walker_set = _split_set(overrides)
    spec = schema.build(SweepSpec, _apply_sets(raw, sweep_set, walker_set), "")
    if overrides:
        src += "\n# command line:\n" + "".join(f"#   --set {k}={v!r}\n" for k, v in {**sweep_set, **walker_set}.items())
    cpaths = tuple(config_mod.resolve_config(n, base_dir) for n in spec.config)
    dicts, labels, scales, durs = _walkers(spec, cpaths)
    axes = tuple(a for a in spec.axis if a.key not in PUSH_AXES)
    push_axes = tuple(a for a in spec.axis if a.key in PUSH_AXES)
    variants, index = _variants(dicts, labels, axes)
    sw = Sweep(spec=spec, source=src, path=p, config_paths=cpaths, config_dicts=tuple(dicts), axes=axes,
               push_axes=push_axes, variants=variants, variant_index=index, dt=variants[0].sim.dt_s,
               labels=tuple(labels), magnitude_scale=tuple(scales), durations=tuple(durs))
    _check_steps(sw)
    return sw


def resolve_sweep(path: str | Path | None) -> Path:
    """A sweep given by path, or by the name of a shipped sweep ('fig5', 'smoke')."""
    if path is None:
        raise ConfigError("no sweep file given")
    p = Path(path)
    if config_mod.is_file(p):
        return p
    if p.suffix != ".toml" and not p.parent.parts:
        shipped = config_mod.package_dir("sweeps") / f"{p.name}.toml"
        if config_mod.is_file(shipped):
            return shipped
    have = sorted(q.stem for q in config_mod.package_dir("sweeps").glob("*.toml"))
    raise ConfigError(f"sweep file not found: {p}{schema.did_you_mean(p.stem, have)} (shipped sweeps: {', '.join(have)})")


def fingerprint(sw: Sweep) -> str:
    """What the results depend on: sweep text, configs, package version, precision, devices."""
    h = hashlib.sha256()
    h.update(sw.source.encode())
    for d in sw.config_dicts:
        h.update(json.dumps(d, sort_keys=True, default=str).encode())
    h.update(f"{__version__}|{np.dtype(walker.native_dtype())}|{jax.default_backend()}|{len(jax.local_devices())}".encode())
    return h.hexdigest()


@dataclasses.dataclass
class Cases:
    """The batch of a sweep: parameters and start states (host arrays), and how to read them back."""

    p: Any
    s: Any
    grid_shape: tuple[int, ...]
    n_grid: int
    control_of: np.ndarray
    """(n_grid,) index (into the batch) of each case's unpushed control."""
    steady_of: np.ndarray
    """(n_grid + n_controls,) (variant, mode) steady-state row of each case."""
    onset_steps: np.ndarray
    push_steps: np.ndarray
    horizon_steps: int
    grid_index: np.ndarray | None = None
    """(n_grid,) flat index into the grid (``grid_shape``) of each pushed case: a shard's share
    (:func:`shard_cases`); None: the whole grid, in order."""


def orbit_lag_steps(sw: Sweep) -> int:
    """Steps after a right heel contact at which early acceptance compares states (0 without it)."""
    if not sw.spec.engine.accept_on_orbit:
        return 0
    return steps_of("acceptance.after_contact_s", sw.spec.acceptance.after_contact_s, sw.dt)


def make_cases(sw: Sweep, st: steady_mod.Steady) -> Cases:
    """Every grid case plus one control per (variant, mode), each from its (variant, mode) steady state."""
    spec, dt = sw.spec, sw.dt
    n_modes = len(spec.modes)
    horizon = steps_of("horizon_s", spec.horizon_s, dt)
    n_dur = len(sw.push_axes[0].values) if sw.push_axes else 1
    base = [walker.params_from_config(c, xp=np) for c in sw.variants]
    acc = spec.acceptance
    orbit_strides = np.int32(acc.strides if spec.engine.accept_on_orbit else 0)
    orbit_scale = np.asarray([acc.position, acc.velocity, acc.phase], base[0].push_force.dtype)
    # (variant x mode, 3, ...): the orbit around the comparison point, one step apart
    snap_q, snap_v, snap_phi = (np.stack([np.asarray(getattr(o, f)) for o in st.orbit_state], axis=1)
                                for f in ("qpos", "qvel", "phi"))
    orbit_lag = np.int32(st.orbit_lag)
    n_var = len(sw.variants)
    T = st.cycle_s.reshape(n_var, n_modes).copy()
    # A (variant, mode) without a measured cycle (it fell, or too few strides) times its pushes by the
    # nominal cycle 2 pi / omega; its cases are flagged baseline_ok = 0 (steady state not converged).
    nominal = np.array([[2 * np.pi / c.cpg.omega_rad_s] * n_modes for c in sw.variants])
    T = np.where(np.isfinite(T), T, nominal)
    snap_step = np.asarray(st.state.step).reshape(n_var, n_modes)
    onset = np.zeros((n_var, n_modes, len(spec.timing_pct)), np.int64)
    for v in range(n_var):
        for m in range(n_modes):
            for ti, pct in enumerate(spec.timing_pct):
                onset[v, m, ti] = int(round(pct / 100.0 * T[v, m] / dt))
    # One parameter row per (variant, mode), then every case as a gather of its row with its own push
    # (vectorised: a 16,000-case grid is built in milliseconds, not one dataclass copy per case).
    def mode_row(v, m, **kw):
        return base[v].replace(reset_mode=np.int32(RESET_MODES.index(spec.modes[m])), reset_start=np.int32(0), **kw)
    vm = list(itertools.product(range(n_var), range(n_modes)))
    pushed_rows = engine.batch([mode_row(
        v, m, orbit_q=snap_q[v * n_modes + m].astype(base[v].orbit_q.dtype),
        orbit_v=snap_v[v * n_modes + m].astype(base[v].orbit_v.dtype),
        orbit_phi=snap_phi[v * n_modes + m].astype(base[v].orbit_phi.dtype), orbit_scale=orbit_scale,
        orbit_strides=orbit_strides, orbit_lag=orbit_lag) for v, m in vm])
    control_rows = engine.batch([mode_row(v, m) for v, m in vm])  # controls: no early acceptance
    idx = np.indices((n_var, n_modes, len(spec.timing_pct), len(spec.magnitude_N), n_dur)).reshape(5, -1)
    v_, m_, ti_, fi_, di_ = idx
    grid_row = v_ * n_modes + m_
    first = np.array([sw.variant_index[v][0] for v in range(n_var)])
    if sw.push_axes:
        dur_steps = np.array([steps_of("push duration", d, dt) for d in sw.push_axes[0].values])[di_]
    else:
        dur_steps = np.array([steps_of("push duration", sw.durations[f], dt) for f in first])[v_]
    start = snap_step[v_, m_].astype(np.int64) + onset[v_, m_, ti_]
    force_dtype = base[0].push_force.dtype
    grid_p = jax.tree_util.tree_map(lambda x: np.asarray(x)[grid_row], pushed_rows).replace(
        push_force=(np.asarray(spec.magnitude_N)[fi_] * np.asarray(sw.magnitude_scale)[first[v_]]).astype(force_dtype),
        push_start=start.astype(np.int32), push_steps=dur_steps.astype(np.int32),
        stop_step=(start + horizon).astype(np.int32))
    n_grid = grid_row.size
    max_onset = onset.max(axis=2)
    cv, cm = np.array([v for v, _ in vm]), np.array([m for _, m in vm])
    c_start = snap_step[cv, cm].astype(np.int64) + max_onset[cv, cm]
    ctrl_p = control_rows.replace(push_force=np.zeros(len(vm), force_dtype), push_start=c_start.astype(np.int32),
                                  push_steps=np.zeros(len(vm), np.int32), stop_step=(c_start + horizon).astype(np.int32))
    steady_row = np.concatenate([grid_row, np.arange(len(vm))])
    onsets = np.concatenate([onset[v_, m_, ti_], max_onset[cv, cm]])
    pushes = np.concatenate([dur_steps, np.zeros(len(vm), np.int64)])
    per_variant_mode = len(spec.timing_pct) * len(spec.magnitude_N) * n_dur
    control_of = n_grid + np.arange(n_grid) // per_variant_mode
    p = jax.tree_util.tree_map(lambda a, b: np.concatenate([a, b]), grid_p, ctrl_p)
    s = steady_mod.take(st, steady_row)
    return Cases(p=p, s=s, grid_shape=sw.shape, n_grid=n_grid, control_of=control_of, steady_of=steady_row,
                 onset_steps=np.asarray(onsets), push_steps=np.asarray(pushes), horizon_steps=horizon)


SHARD_FILE = "shard.nc"
"""A shard's results: the grid's arrays with its own cases filled in (``in_shard``); not named
``results.nc``, so that no command draws limits or figures from a part of the grid."""


def shard_folder(out_dir: str | Path, shard: tuple[int, int]) -> Path:
    """Where shard ``(K, N)`` of a sweep run into ``out_dir`` lives: ``out_dir/shard-K-of-N``."""
    return Path(out_dir) / f"shard-{shard[0]}-of-{shard[1]}"


def check_shard(sw: Sweep, shard: tuple[int, int]) -> None:
    """Shard ``(K, N)`` is one of ``sw``'s: N in [1, pushed cases], K in [0, N - 1], a grid sweep."""
    k, n = shard
    if n < 1 or not 0 <= k < n:
        raise ConfigError(f"--shard {k}/{n}: must be K/N with N >= 1 and K in [0, N - 1]")
    if n > sw.n_cases:
        raise ConfigError(f"--shard {k}/{n}: the sweep has {sw.n_cases} pushed cases, fewer than N = {n} shards; "
                          f"choose N in [1, {sw.n_cases}]")
    if sw.spec.method == "bisect":
        raise ConfigError("--shard: a method = \"bisect\" sweep cannot be sharded (each bisection round refines the "
                          "limits that the whole grid's outcomes give); run it in one process, or shard its "
                          "method = \"grid\" sweep")


def shard_fingerprint(fp: str, shard: tuple[int, int]) -> str:
    """A shard's own fingerprint (its folder, checkpoint and ``shard.nc``): the sweep's and (K, N)."""
    return hashlib.sha256(f"{fp}|shard {shard[0]}/{shard[1]}".encode()).hexdigest()


def shard_cases(cases: Cases, shard: tuple[int, int]) -> Cases:
    """Shard ``(K, N)`` of a sweep's cases: the pushed cases whose flat grid index is K modulo N
    (interleaved, so each shard gets a like share of every walker, mode, timing and magnitude and the
    shards take about equally long) and every control (each pushed case's phase shift and baseline_ok
    need its (walker, mode)'s control; they are few), in the batch's order."""
    k, n = shard
    g = np.arange(k, cases.n_grid, n)
    rows = np.concatenate([g, np.arange(cases.n_grid, len(cases.steady_of))])
    pick = lambda tree: jax.tree_util.tree_map(lambda x: np.asarray(x)[rows], tree)
    return dataclasses.replace(cases, p=pick(cases.p), s=pick(cases.s), n_grid=len(g),
                               control_of=len(g) + cases.control_of[g] - cases.n_grid, steady_of=cases.steady_of[rows],
                               onset_steps=np.asarray(cases.onset_steps)[rows],
                               push_steps=np.asarray(cases.push_steps)[rows], grid_index=g)


def _import_quietly(*names: str, spans: list | None = None) -> None:
    """Import modules ahead of their use, in order; a failure is left to that use to report. ``spans``
    gets ``(name, start, end)`` of each (``time.perf_counter`` s)."""
    for name in names:
        t0 = time.perf_counter()
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 (the real import, later, raises it)
            pass
        if spans is not None:
            spans.append((name, t0, time.perf_counter()))


def _timeline(t0: float, steady_info: dict, rollout_info: dict, programs, steady_programs, imports=()) -> dict:
    """When each part of a sweep ran, in s after the sweep's start: the steady states' and the rollout's
    start and chunk ends, and every program lowering and compile finished by the rollout's end (what,
    cases, start, end, thread, whose; a bucket compaction never reached may still be compiling). For
    finding what runs beside what (``benchmarks/sweep_timeline.py`` prints it)."""
    rel = lambda t: round(float(t) - t0, 4)
    ev = [(what, n, rel(a), rel(b), th, whose) for whose, pr in (("steady", steady_programs), ("rollout", programs))
          if pr is not None for what, n, a, b, th in pr.events]
    out = {"programs": sorted(ev, key=lambda e: e[2]),
           "imports": [(name, rel(a), rel(b)) for name, a, b in list(imports)]}  # (those finished by now)
    for name, inf in (("steady", steady_info), ("rollout", rollout_info)):
        if inf.get("start_t") is not None:  # (steady states resumed from a file: none)
            out[f"{name}_start_s"] = rel(inf["start_t"])
            out[f"{name}_chunk_end_s"] = [rel(t) for t in inf.get("chunk_end_t", [])]
            out[f"{name}_batch"] = list(inf.get("batch_sizes", []))
            out[f"{name}_chunk_phases"] = [list(ph) for ph in inf.get("chunk_phases", [])]
    return out


def _finished(out: Path, fp: str, resume: bool, log, name: str = "results.nc"):
    """The results of a sweep (or shard) already finished in ``out`` (its ``name``: ``results.nc``, or a
    shard's ``shard.nc``; ``--resume``: nothing is simulated), or None; refuses a folder that holds
    another sweep, or any sweep without ``resume``."""
    from mjx_walker.io import results

    res_file = out / name
    if res_file.exists():
        if not resume:
            raise ConfigError(f"--out {out}: holds a finished sweep ({name}); pass --resume to redraw its files "
                              "without recomputing, or choose a new --out")
        ds = results.open_results(res_file)
        if ds.attrs.get("fingerprint") != fp:
            raise ConfigError(f"--out {out}: its {name} was made by other inputs; choose a new --out")
        log(f"finished already: {'redrawing boundaries.csv and fig5.png from results.nc' if name == 'results.nc' else name + ' kept'}"
            " (nothing simulated)")
        return ds
    marker = out / "sweep.toml"
    if marker.exists() and not resume:
        raise ConfigError(f"--out {out}: holds an unfinished sweep; pass --resume to continue it, or choose a new --out")
    if marker.exists() and (out / "fingerprint").is_file() and (out / "fingerprint").read_text().strip() != fp:
        raise ConfigError(f"--out {out}: holds a sweep of other inputs (sweep file, configs, version or precision "
                          "differ); choose a new --out")
    return None


def _compile_ahead(sw: Sweep, w, st, programs: engine.Programs, stack: contextlib.ExitStack, shard=None):
    """``engine.precompile``: the steady states' program is
    lowered first (unless they were resumed), then the rollout's buckets (of ``w``) on a background
    thread while the steady states run (the rollout's shapes are known before its steady states are).
    Both start compiling from the initial states' shapes, before those states are computed (with a cold
    cache, computing them is a compile of its own: the chunk programs' longer compiles start first).
    Returns the steady states' batch and program."""
    first = steady_programs = None
    if st is None:
        p0 = steady_mod.params(w, sw.variants, sw.spec.modes, sw.spec.steady)
        s0 = engine.init_shapes(w, p0)
        steady_programs = stack.enter_context(steady_mod.compile_ahead(
            w, (p0, s0), sw.spec.steady, orbit_lag_steps(sw), sw.spec.engine.unroll))
    tmpl = make_cases(sw, steady_mod.template(s0 if st is None else st.state, orbit_lag_steps(sw)))
    if shard is not None:
        tmpl = shard_cases(tmpl, shard)
    engine.compile_ahead(programs, tmpl.p, tmpl.s, compact=sw.spec.engine.compact, background=True)
    if st is None:
        first = (p0, engine.init_batch(w, p0))
    return first, steady_programs


def _steady_states(sw: Sweep, w, first, steady_programs, progress_bar: bool, log) -> steady_mod.Steady:
    """Every (walker, mode) walked to its steady gait, in one batched rollout."""
    log(f"steady states: {len(sw.variants)} variant(s) x {len(sw.spec.modes)} mode(s), "
        f"{sw.spec.steady.settle_s:g} s + {sw.spec.steady.after_switch_s:g} s")
    bar = progress.Bar("steady", enabled=progress_bar)
    try:
        return steady_mod.run(w, sw.variants, sw.spec.modes, sw.spec.steady, progress=bar,
                              orbit_lag=orbit_lag_steps(sw), unroll=sw.spec.engine.unroll, batch=first,
                              programs=steady_programs)
    finally:
        bar.close()


def _warn_unconverged(sw: Sweep, st: steady_mod.Steady, log) -> None:
    why = steady_mod.why_not_converged(st, sw.spec.steady)
    if any(why):
        n_modes = len(sw.spec.modes)
        names_ = [f"{sw.config_names()[sw.variant_index[i // n_modes][0]]}/{sw.spec.modes[i % n_modes]} ({w_})"
                  for i, w_ in enumerate(why) if w_]
        log(f"WARNING: steady state not converged for {', '.join(names_)} (see steady.npz: walking, change_pct); "
            "their cases are marked baseline_ok = 0")


def _grid(sw: Sweep, w, st, cases: Cases, chunk: int, out: Path, fp: str, resume: bool, progress_bar: bool,
          interrupt_after_chunks, programs: engine.Programs, steady_programs, times: dict, imports=()):
    """The grid's cases in one batched rollout (checkpointed), as the results' contents (``results.contents``)."""
    from mjx_walker.io import results

    eng = sw.spec.engine
    steps = int(cases.onset_steps.max()) + cases.horizon_steps
    bar = progress.Bar("sweep", enabled=progress_bar)
    t_run = time.perf_counter()
    try:
        res = engine.rollout(w, cases.p, cases.s, steps, chunk_steps=chunk, compact=eng.compact,
                             progress=bar, checkpoint=out / "checkpoint.npz",
                             checkpoint_s=eng.checkpoint_s, resume=resume, fingerprint=fp,
                             interrupt_after_chunks=interrupt_after_chunks, unroll=eng.unroll,
                             precompile=eng.precompile, programs=programs)
    finally:
        bar.close()
    t0 = times.pop("t0")
    info = dict(res.info, **times, sweep_wall_s=time.perf_counter() - t0, rollout_wall_s=time.perf_counter() - t_run,
                prepare_compile_s=(steady_programs.caller_s if steady_programs is not None else 0.0)
                + programs.caller_s,
                timeline=_timeline(t0, st.info, res.info, programs, steady_programs, imports),
                steady_wall_s=st.wall_s, steady_compile_s=st.info.get("compile_s", np.nan),
                steady_precompile_misses=st.info.get("precompile_misses", 0),
                peak_bytes=engine.peak_device_bytes(),
                program_store=_store_counts(programs, steady_programs))
    t_build = time.perf_counter()
    c = results.contents(sw, st, cases, res.state, info, fp)
    c["attrs"]["contents_s"] = time.perf_counter() - t_build
    return c


def _store_counts(*programs) -> dict:
    """The program store's counts (``program_store.COUNTS``) summed over these programs (None, or no store: 0)."""
    stores = [q.store for q in programs if q is not None and q.store is not None]
    return {k: sum(s.counts()[k] for s in stores) for k in program_store.COUNTS}


def _cases_and_results(sw: Sweep, w, st, chunk: int, out: Path, fps: tuple[str, str], resume: bool,
                       progress_bar: bool, log, interrupt_after_chunks, programs: engine.Programs,
                       stack: contextlib.ExitStack, t0: float, shard, imports=()):
    """Steady states (resumed or walked), the cases (a shard's share of them) and their results: the
    grid's, refined by the bisection rounds for ``method = "bisect"``. ``fps``: the sweep's fingerprint
    (its steady states) and the run's (a shard's own: its checkpoint and results)."""
    from mjx_walker.io import results

    fp, run_fp = fps
    grid_file = out / "grid.nc"  # bisect: the grid's results, kept while the rounds run
    ds = results.open_results(grid_file) if resume and grid_file.is_file() else None
    if ds is not None and ds.attrs.get("fingerprint") != run_fp:
        ds = None
    first = steady_programs = None
    if sw.spec.engine.precompile and ds is None:
        first, steady_programs = _compile_ahead(sw, w, st, programs, stack, shard)
    t_steady = time.perf_counter()
    if st is None:
        st = _steady_states(sw, w, first, steady_programs, progress_bar, log)
        results.save_steady(out / "steady.npz", st, sw, fp)
    _warn_unconverged(sw, st, log)
    t_cases = time.perf_counter()
    cases = make_cases(sw, st)
    if shard is not None:
        cases = shard_cases(cases, shard)
    times = {"t0": t0, "prepare_s": t_steady - t0, "steady_call_s": t_cases - t_steady,
             "cases_s": time.perf_counter() - t_cases}
    log(f"cases: {cases.n_grid} pushed{f' (shard {shard[0]} of {shard[1]})' if shard else ''} + "
        f"{len(cases.steady_of) - cases.n_grid} controls, horizon {sw.spec.horizon_s:g} s")
    c = None
    if ds is None:
        c = _grid(sw, w, st, cases, chunk, out, run_fp, resume, progress_bar, interrupt_after_chunks, programs,
                  steady_programs, times, imports)
        if sw.spec.method == "bisect":
            ds, c = results.dataset(c), None
            results.save(ds, grid_file)
    if sw.spec.method == "bisect":
        ds = boundary.run(sw, cases, ds, w, out, run_fp, chunk, resume, progress_bar, log)
    if shard is not None:
        (ds.attrs if ds is not None else c["attrs"]).update(
            {"shard": f"{shard[0]}/{shard[1]}", "shard_index": shard[0], "shard_count": shard[1],
             "sweep_fingerprint": fp})
    return c, ds


def _write(sw: Sweep, c: dict | None, ds, out: Path, name: str, writer=None) -> tuple[dict, Any]:
    """A finished run's files: its results (``name``; from the contents ``c``, or the Dataset ``ds``), and
    for a whole sweep's ``results.nc`` the derived files; the intermediate files go. With a ``writer``
    (``io.writer.Writer``) and contents, that process writes them. Returns what each part took (s:
    ``wait`` (for imports), ``build``, ``save``, ``boundaries``, ``plot``; ``where`` they were written), and
    the Dataset where this process made or had it (None where the writer process made it)."""
    derived = name == "results.nc"
    if c is not None and writer is not None:
        phases = writer.write(c, out, name, derived)
    else:
        t0 = time.perf_counter()
        from mjx_walker.io import writer as writer_mod  # (imported ahead in a thread: this waits for it)

        t1 = time.perf_counter()
        if ds is None:
            ds, phases = writer_mod.write_files(c, out, name, derived)
        else:
            phases = {"build": 0.0, **writer_mod.save_files(ds, out, name, derived)}
        phases = dict(phases, wait=t1 - t0, where="inline")
    (out / "grid.nc").unlink(missing_ok=True)
    if sw.spec.method == "bisect":
        boundary.remove_rounds(out, sw.spec.bisect.rounds)
    (out / "checkpoint.npz").unlink(missing_ok=True)
    return phases, ds


def _use_writer(sw: Sweep) -> bool:
    """Whether a writer process writes the run's files (``engine.writer``; a bisecting sweep's Dataset is
    made in this process for its rounds, so it writes it itself)."""
    mode = sw.spec.engine.writer
    if sw.spec.method == "bisect" or mode == "inline":
        return False
    return mode == "process" or jax.default_backend() != "cpu"


def run(sw: Sweep, out_dir: str | Path, resume: bool = False, progress_bar: bool = True, log=None,
        interrupt_after_chunks: int | None = None, shard: tuple[int, int] | None = None, dataset: bool = True,
        writer=None):
    """Run (or resume) a sweep into ``out_dir``; returns the results as an ``xarray.Dataset`` (with
    ``dataset=False``: only its attributes, a dict, without reading the files back: what the command
    line prints). ``writer``: an ``io.writer.Writer`` started ahead (the command line starts it with the
    process, so that its imports are done by the time the results are); the run closes it, used or not.

    ``shard=(K, N)``: only shard K of N (:func:`shard_cases`: every steady state and control, every
    N-th pushed case), into ``out_dir/shard-K-of-N`` (its own checkpoint and ``resume``), written as
    ``shard.nc`` (no derived files); :func:`mjx_walker.experiments.shards.merge` joins the N shards
    into the ``results.nc`` of one run. Raises :class:`ConfigError` if ``out_dir`` holds a finished or
    a different sweep and ``resume`` is not set (or the shard is not one of this sweep's), and
    :class:`mjx_walker.engine.RolloutInterrupted` after saving progress when interrupted.
    """
    with contextlib.ExitStack() as owned:  # a writer handed in is closed when the run ends, used or not
        if writer is not None:
            owned.enter_context(writer)
        return _run(sw, out_dir, resume, progress_bar, log, interrupt_after_chunks, shard, dataset, writer)


def _run(sw: Sweep, out_dir, resume: bool, progress_bar: bool, log, interrupt_after_chunks, shard, dataset: bool,
         given):
    """:func:`run`'s work (``given``: the writer handed in, or None)."""
    from mjx_walker.io import results

    log = log or (lambda msg: None)
    fp = fingerprint(sw)
    if shard is not None:
        check_shard(sw, shard)
        out, run_fp, name = outputs.prepare_dir(shard_folder(out_dir, shard)), shard_fingerprint(fp, shard), SHARD_FILE
    else:
        out, run_fp, name = outputs.prepare_dir(out_dir), fp, "results.nc"
    writer = None
    ds = _finished(out, run_fp, resume, log, name)
    if ds is not None:
        if shard is None:
            from mjx_walker.io import plots

            plots.write_derived(ds, out)
        return ds if dataset else dict(ds.attrs)
    if given is not None and not _use_writer(sw):  # (its process is not needed: it goes now)
        given.close()
        given = None
    (out / "sweep.toml").write_text(sw.source)
    (out / "fingerprint").write_text(run_fp + "\n")
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:  # the programs' compile threads and the writer end with the run
        imports: list = []  # (the import thread's spans)
        if _use_writer(sw):
            from mjx_walker.io.writer import Writer

            writer = given if given is not None else stack.enter_context(Writer())
        else:
            # What writing the results needs (xarray with pandas, matplotlib) is imported from the start, in a
            # thread: it slows this thread's host work beside it (the interpreter lock), but less than it costs.
            threading.Thread(target=_import_quietly, args=("xarray", "mjx_walker.io.plots"),
                             kwargs={"spans": imports}, daemon=True).start()
        w = walker.make_walker(sw.variants[0])
        st = results.load_steady(out / "steady.npz", fp) if (resume and (out / "steady.npz").is_file()) else None
        eng = sw.spec.engine
        chunk = max(1, steps_of("engine.chunk_s", eng.chunk_s, sw.dt))
        stack.enter_context(_switch_interval(SWITCH_INTERVAL_MS))
        programs = stack.enter_context(engine.Programs(w, chunk, unroll=eng.unroll))
        c, ds = _cases_and_results(sw, w, st, chunk, out, (fp, run_fp), resume, progress_bar, log,
                                   interrupt_after_chunks, programs, stack, t0, shard, imports)
        phases, ds = _write(sw, c, ds, out, name, writer)  # (a Dataset made here is returned as built)
    phases["total_s"] = time.perf_counter() - t0  # the run from its start to its files written
    if writer is not None and writer.ready_at is not None:  # when its imports were done, after its start
        phases["writer_ready_s"] = writer.ready_at - writer.started
    write_phases = json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in phases.items()})
    if ds is None and dataset:
        ds = results.open_results(out / name)
    if ds is None:
        return dict(c["attrs"], write_phases_s=write_phases, total_s=phases["total_s"])
    ds.attrs.update(write_phases_s=write_phases, total_s=phases["total_s"])  # (in memory only)
    return ds if dataset else dict(ds.attrs)
