"""Steady states per reset mode (paper Sec. 4.2: "after the walking model achieved steady walking").

For every walker variant and reset mode, in one batched rollout: walk ``settle_s`` without reset,
switch the mode on (phi_hat = phi), walk ``after_switch_s`` more, and keep the state at the last
right heel contact. The cycle of that mode's own steady gait (the mean of the last ``strides``
right-HC-to-HC durations) defines "% of the gait cycle" for the pushes. A steady state counts as
converged when the largest change between consecutive strides among those last ones is at most
``tolerance_pct`` of the cycle and the walker is still walking; the stride durations since the switch
are kept, so anyone can see the cycle stop changing.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from . import analysis, engine, walker
from .config import ConfigError, WalkerConfig, steps_of
from .schema import flag, integer, number
from .state import Outcome

MAX_STRIDES = 200
"""Stride durations kept per steady case (a 200 s run at 1 s per stride)."""


@dataclasses.dataclass(frozen=True)
class SteadySpec:
    """The ``[steady]`` table of a sweep file."""

    settle_s: float = number(0, 600, "s", "walked without reset before the mode is switched on", default=10.0)
    after_switch_s: float = number(0, 600, "s", "walked with the mode on before the steady state is taken",
                                   lo_open=True, default=20.0)
    strides: int = integer(2, 100, "", "last strides whose mean duration is the cycle", default=5)
    tolerance_pct: float = number(0, 100, "%", "largest stride-to-stride change among them for 'converged'",
                                  lo_open=True, default=0.5)
    delays_at_switch: bool = flag("neural delays and activation dynamics (if any) are switched on with the "
                                  "reset mode, not from the start", default=True)


@dataclasses.dataclass
class Steady:
    """Steady states of ``n`` (variant, mode) cases (host arrays, case axis first).

    Attributes:
      state: the State at the last right heel contact (step = its absolute step).
      orbit_state: three States, ``orbit_lag`` - 1, ``orbit_lag`` and + 1 steps after the latest right
        heel contact (the reference of early acceptance; three times ``state`` for lag 0).
      cycle_s: (n,) mean right-HC-to-HC duration of the last ``strides`` strides (s).
      change_pct: (n,) largest change between consecutive strides among them (% of cycle_s).
      strides_s: (n, MAX_STRIDES) stride durations since the switch, in order (NaN padded).
      converged: (n,) bool; walking: (n,) bool still walking at the end; outcome: (n,) codes.
      hc_step: (n,) int step of the heel contact the state was taken at.
    """

    state: object
    cycle_s: np.ndarray
    change_pct: np.ndarray
    strides_s: np.ndarray
    converged: np.ndarray
    walking: np.ndarray
    outcome: np.ndarray
    hc_step: np.ndarray
    wall_s: float
    info: dict
    orbit_state: object = None
    orbit_lag: int = 0


def _hc_sample(w, p, s):
    return dict(step=s.step, n_hc=s.n_hc[0], last_hc=s.last_hc[0], outcome=s.outcome)


LEAN_RECORD_S = 0.1
"""Lean steady states: heel-contact samples about this far apart (exact while a foot's heel contacts are
further apart than that: checked)."""
TAIL_CYCLES = 3
"""Lean steady states: the snapshots are kept in whole chunks at the end holding this many nominal
cycles and the orbit lag (two strides and the lag are needed: see :func:`run`)."""


def _steps(spec: SteadySpec, dt: float, lean: bool = False) -> tuple[int, int, int]:
    """(settle, total, every): steps walked without reset, steps in all, and the record interval (about
    5 ms, or :data:`LEAN_RECORD_S` if ``lean``, dividing ``total``)."""
    settle = steps_of("steady.settle_s", spec.settle_s, dt)
    total = settle + steps_of("steady.after_switch_s", spec.after_switch_s, dt)
    every = max(1, int(round((LEAN_RECORD_S if lean else 0.005) / dt)))
    while total % every:
        every -= 1
    return settle, total, every


def start(w: walker.Walker, cfgs: list[WalkerConfig], modes: tuple[str, ...], spec: SteadySpec):
    """``(p, s)``: the steady-state rollout's batch, every (config, mode) pair config-major (host
    arrays): parameters with the mode switched on after ``settle_s`` and the end after
    ``after_switch_s`` more, and the initial states (``walker.init_state``). Computed once per sweep:
    :func:`template` takes the states' shapes, :func:`run` starts from it."""
    settle, total, _ = _steps(spec, w.dt)
    plist = [walker.params_from_config(c, reset=m, reset_start_s=settle * w.dt, stop_s=total * w.dt, xp=np)
             for c in cfgs for m in modes]
    if spec.delays_at_switch:
        plist = [q.replace(delay_start=np.int32(settle)) for q in plist]
    p = engine.batch(plist)
    return p, engine.init_batch(w, p)


def template(states, orbit_lag: int = 0) -> Steady:
    """A :class:`Steady` of the right shapes and dtypes but no simulation (zero states at step 0, no
    measured cycle), shaped as ``states`` (:func:`start`'s initial states, or resumed steady states):
    what the sweep builds its batch from to compile the rollout before the steady states exist
    (``engine.precompile``). Its values mean nothing."""
    s = jax.tree_util.tree_map(lambda a: np.zeros(np.shape(a), np.asarray(a).dtype), states)
    n = int(np.shape(s.step)[0])
    nan = np.full(n, np.nan)
    return Steady(state=s, cycle_s=nan, change_pct=nan, strides_s=np.full((n, MAX_STRIDES), np.nan),
                  converged=np.zeros(n, bool), walking=np.zeros(n, bool), outcome=np.zeros(n, np.int32),
                  hc_step=np.zeros(n, np.int64), wall_s=0.0, info={}, orbit_state=(s,) * 3, orbit_lag=int(orbit_lag))


def _setup(w: walker.Walker, spec: SteadySpec, orbit_lag: int, lean: bool = False, cycle_s: float = 1.0) -> dict:
    """The steady-state rollout's own arguments: its steps, chunk, recorder and snapshot lags, and
    ``tail``: the last steps, in whole chunks, in which the snapshots are kept (all of them unless
    ``lean``: then the whole chunks holding :data:`TAIL_CYCLES` cycles of ``cycle_s`` (s) and the lag;
    the steps before run a program without the snapshots' per-step selects)."""
    _, total, every = _steps(spec, w.dt, lean)
    chunk = engine.chunking(total, int(round(1.0 / w.dt)), every)[0]
    tail = total
    if lean:
        need = int(math.ceil(TAIL_CYCLES * cycle_s / w.dt)) + orbit_lag + 1
        tail = min(total, chunk * int(math.ceil(need / chunk)))
    return dict(steps=total, chunk_steps=chunk, recorder=engine.Recorder(every, _hc_sample),
                snapshot=(0,) + ((orbit_lag - 1, orbit_lag, orbit_lag + 1) if orbit_lag else ()), tail=tail)


def nominal_cycle_s(cfgs: list[WalkerConfig]) -> float:
    """The longest nominal gait cycle (2 pi / omega, s) among the configs."""
    return max(2 * math.pi / c.cpg.omega_rad_s for c in cfgs)


class SteadyPrograms:
    """The steady-state rollout's programs (:func:`compile_ahead`): ``tail``, the program with the
    snapshots, and ``bulk`` (None unless lean), the one without them that steps the walk before the
    tail. A context manager that ends both programs' compile threads."""

    def __init__(self, tail: engine.Programs, bulk: engine.Programs | None = None, tail_args=None,
                 host_below: int = 0):
        self.tail, self.bulk = tail, bulk
        self._tail_args, self._host_below = tail_args, host_below

    def lower_tail(self) -> None:
        """Lean: start lowering the tail's program on a background thread, if not yet started. The
        sweep calls this after it has queued its own programs' lowering, so that no tracing runs beside
        its host work before the steady states (the tail is needed only after the bulk's walk)."""
        if self._tail_args is not None:
            p, s, snapshot = self._tail_args
            self._tail_args = None
            engine.compile_ahead(self.tail, p, s, snapshot, host_below=self._host_below, background=True)

    @property
    def caller_s(self) -> float:
        """Time :func:`compile_ahead` kept its caller lowering the first program (s)."""
        return sum(pr.caller_s for pr in (self.bulk, self.tail) if pr is not None)

    @property
    def events(self) -> list[tuple]:
        """Both programs' lowerings and compiles (:attr:`mjx_walker.engine.Programs.events`)."""
        return [e for pr in (self.bulk, self.tail) if pr is not None for e in pr.events]

    def close(self, wait: bool = True) -> None:
        for pr in (self.bulk, self.tail):
            if pr is not None:
                pr.close(wait)

    def __enter__(self) -> "SteadyPrograms":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(wait=exc_type is None)


def compile_ahead(w: walker.Walker, cfgs: list[WalkerConfig], batch, spec: SteadySpec, orbit_lag: int = 0,
                  unroll: int = 1, host_below: int = 0, lean: bool = False) -> SteadyPrograms:
    """The steady-state rollout's programs for :func:`start`'s ``batch`` of ``cfgs``, compiling in threads: pass
    them to :func:`run` as ``programs``. The first program the rollout runs is lowered now, on this
    thread (a sweep lowers its own programs only after it, so that their tracing does not slow the
    steady states' start); a lean rollout's tail program is lowered on a background thread when
    :meth:`SteadyPrograms.lower_tail` is called (by :func:`run` at the latest)."""
    kw = _setup(w, spec, orbit_lag, lean, nominal_cycle_s(cfgs))
    tail = engine.Programs(w, kw["chunk_steps"], kw["recorder"], kw["snapshot"], unroll)
    if kw["tail"] == kw["steps"]:
        engine.compile_ahead(tail, *batch, kw["snapshot"], host_below=host_below)
        return SteadyPrograms(tail)
    bulk = engine.Programs(w, kw["chunk_steps"], kw["recorder"], (), unroll)
    engine.compile_ahead(bulk, *batch, None, host_below=host_below)
    return SteadyPrograms(tail, bulk, (*batch, kw["snapshot"]), host_below)


def _offset(progress, done0: int, total: int):
    """A progress callback for a part of the steady-state rollout: its work counted after ``done0``
    case-steps, out of ``total``."""
    if progress is None:
        return None
    return lambda i: progress(dict(i, steps_done=done0 + i["steps_done"], steps_total=total))


def _whole(w, cfgs, modes, spec, progress, host_below, orbit_lag, unroll, batch) -> Steady:
    """A lean run's fallback: the steady states of the whole walk with the snapshots and 5 ms samples."""
    whole = run(w, cfgs, modes, spec, progress, host_below, orbit_lag, unroll, batch, None, lean=False)
    whole.info["lean_fallback"] = 1
    return whole


def run(w: walker.Walker, cfgs: list[WalkerConfig], modes: tuple[str, ...], spec: SteadySpec,
        progress=None, host_below: int = 0, orbit_lag: int = 0, unroll: int = 1, batch=None,
        programs: SteadyPrograms | None = None, lean: bool = False) -> Steady:
    """Steady states of every (config, mode) pair, config-major, in one batched rollout
    (``host_below``, ``unroll``: see :func:`mjx_walker.engine.rollout`), and the states ``orbit_lag``
    steps after the latest right heel contact. ``batch``: :func:`start`'s, if already computed;
    ``programs``: :func:`compile_ahead`'s (made with the same ``lean``).

    ``lean``: the same steady states, cheaper per step on an accelerator. The heel contacts are sampled
    every :data:`LEAN_RECORD_S` instead of every 5 ms, and the walk runs in two parts: all but its
    last chunks without the snapshots (their selects cost every step), then the tail with them. The
    tail holds at least two strides and the lag, so each snapshot is the one the whole walk would keep;
    if some walking case's stride is longer than that, or two of its right heel contacts fall in one
    0.1 s sample, the steady states are run again whole. (Of a
    case that fell, which has no steady state, the snapshot is whatever state the tail began with.)"""
    dt = w.dt
    settle = _steps(spec, dt)[0]
    p, s = batch if batch is not None else start(w, cfgs, modes, spec)
    kw = _setup(w, spec, orbit_lag, lean, nominal_cycle_s(cfgs))
    total, tail = kw.pop("steps"), kw.pop("tail")
    if programs is not None and (programs.bulk is not None) != (tail < total):
        raise ValueError("steady.run: programs were made for another lean setting")
    n = int(np.shape(s.step)[0])
    common = dict(chunk_steps=kw["chunk_steps"], recorder=kw["recorder"], host_below=host_below, unroll=unroll)
    parts = []
    s_tail = s
    if programs is not None:
        programs.lower_tail()  # (if the caller has not yet)
    if tail < total:
        parts.append(engine.rollout(w, p, s, total - tail, **common, progress=_offset(progress, 0, n * total),
                                    programs=programs.bulk if programs is not None else None))
        s_tail = parts[-1].state
    parts.append(engine.rollout(w, p, s_tail, tail, **common, snapshot=kw["snapshot"],
                                progress=_offset(progress, n * (total - tail), n * total),
                                programs=programs.tail if programs is not None else None))
    res = parts[-1]
    rec = {k: np.concatenate([r.records[k] for r in parts if r.records is not None], axis=1) for k in res.records}
    info = dict(res.info)
    for k in ("compile_s", "run_s", "wall_s", "chunks", "steps_computed", "compile_work_s", "precompile_misses",
              "transfer_s", "host_chunks"):
        info[k] = sum(r.info.get(k, 0) for r in parts)
    for k in ("chunk_end_t", "chunk_run_s", "batch_sizes", "active_per_chunk"):
        info[k] = [x for r in parts for x in r.info.get(k, [])]
    info["start_t"] = parts[0].info.get("start_t")
    info["tail_steps"] = tail
    outcome = np.asarray(res.state.outcome)
    walking = outcome == Outcome.WALKING
    snap, *orbit = res.snapshot
    orbit = tuple(orbit) if orbit_lag else (snap,) * 3
    # Each reference is the latest of its lag: if the run ended between them, the last comes from the
    # stride before (the same point of the orbit on a converged gait), but every one must be after the switch.
    first_ref = np.min([np.asarray(o.step) for o in (snap, *orbit)], axis=0)
    if tail < total and (np.any(np.diff(rec["n_hc"], axis=1) > 1)
                         or np.any(walking & (first_ref <= np.asarray(s_tail.step)))):
        # Lean, but two right heel contacts fell in one 0.1 s sample (one is lost: the strides need the
        # 5 ms samples), or some walking case's snapshot was not taken in the tail (a stride longer than
        # it; a state after a step is later than the tail's start): the whole walk, as without lean. (A
        # case that fell has no steady state either way: its cases are flagged baseline_ok = 0.)
        return _whole(w, cfgs, modes, spec, progress, host_below, orbit_lag, unroll, (p, s))
    strides = np.full((n, MAX_STRIDES), np.nan)
    cycle = np.full(n, np.nan)
    change = np.full(n, np.nan)
    for i in range(n):
        hc = analysis.event_steps(rec["n_hc"][i], rec["last_hc"][i])
        hc = hc[hc >= settle]  # heel contacts after the switch
        T = np.diff(hc) * dt
        strides[i, :min(T.size, MAX_STRIDES)] = T[:MAX_STRIDES]
        if T.size >= spec.strides:
            tail_T = T[-spec.strides:]
            cycle[i] = tail_T.mean()
            change[i] = 100 * np.max(np.abs(np.diff(tail_T))) / tail_T.mean()
    converged = walking & np.isfinite(change) & (change <= spec.tolerance_pct)
    hc_step = np.asarray(snap.last_hc)[:, 0]
    if np.any(walking & (np.asarray(snap.step) < settle)):
        raise ConfigError("steady: no right heel contact after the switch in some case; lengthen "
                          "steady.after_switch_s")
    if np.any(walking & (first_ref < settle)):
        raise ConfigError(f"steady: no state {orbit_lag * dt:g} s after a right heel contact since the switch in "
                          "some case; lengthen steady.after_switch_s or shorten acceptance.after_contact_s")
    return Steady(state=snap, cycle_s=cycle, change_pct=change, strides_s=strides, converged=converged,
                  walking=walking, outcome=outcome, hc_step=hc_step, wall_s=info["wall_s"], info=info,
                  orbit_state=orbit, orbit_lag=int(orbit_lag))


def why_not_converged(steady: Steady, spec: SteadySpec) -> list:
    """Per case, why its steady state did not converge (None where it did): it fell or went unstable,
    its walk after the switch held fewer than ``spec.strides`` strides (the walk is too short for its
    cycle), or its last strides still differ by more than ``spec.tolerance_pct``."""
    out = []
    for conv, walking, change in zip(steady.converged, steady.walking, steady.change_pct):
        if conv:
            out.append(None)
        elif not walking:
            out.append("it did not keep walking")
        elif not np.isfinite(change):
            out.append(f"fewer than {spec.strides} strides after the switch: lengthen steady.after_switch_s")
        else:
            out.append(f"its last {spec.strides} strides differ by {change:.2f} % > {spec.tolerance_pct:g} %")
    return out


def take(steady: Steady, idx) -> object:
    """The steady states of cases ``idx`` (host arrays), tallies started afresh."""
    s = jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], steady.state)
    return walker.restart(s)  # element-wise, on the host arrays (no device round trip)
