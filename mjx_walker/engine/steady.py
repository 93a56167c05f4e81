"""Steady states per reset mode (paper Sec. 4.2: "after the walking model achieved steady walking").

For every walker variant and reset mode, in one batched rollout: walk ``settle_s`` without reset,
switch the mode on (phi_hat = phi), walk ``after_switch_s`` more, and keep the state at the last
right heel contact. The cycle of that mode's own steady gait (the mean of the last ``strides``
right-HC-to-HC durations) defines "% of the gait cycle" for the pushes. A steady state counts as
converged when the largest change between consecutive strides among those last ones is at most
``tolerance_pct`` of the cycle and the walker is still walking; the stride durations since the switch
are kept, so anyone can see the cycle stop changing.

How: the walk is one plain rollout (no recorder, no snapshots: the program is a sweep's chunk
program, on either backend) that keeps every case's state at each chunk end (:data:`CHUNK_S`). Each
state holds the steps of its latest right heel contacts (``tally.hc_recent``), which time every stride;
each kept state (the one at the last heel contact, and for early acceptance those around its lag) is
then walked again from the last chunk end before it, exactly to its step (the same program and
states: the same numbers).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from mjx_walker import engine
from mjx_walker.model import walker
from mjx_walker.config.walker_config import ConfigError, WalkerConfig, steps_of
from mjx_walker.config.schema import flag, integer, number
from mjx_walker.model.state import NO_STEP, TALLY_RECENT, Outcome

MAX_STRIDES = 200
"""Stride durations kept per steady case (a 200 s run at 1 s per stride)."""

CHUNK_S = 0.5
"""The steady walk's chunk (s of simulated time). A state keeps its latest :data:`TALLY_RECENT` right
heel contacts, so the states at the chunk ends time every stride longer than ``CHUNK_S / TALLY_RECENT``
(shorter ones are reported, never guessed); a kept state is walked again over at most one chunk."""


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
    untimed: np.ndarray | None = None
    """(n,) bool: some stride was too short to time from the chunk ends (:data:`CHUNK_S`); None: none was
    (or not known: steady states loaded from a file)."""


def _steps(spec: SteadySpec, dt: float) -> tuple[int, int]:
    """(settle, total): steps walked without reset, and steps in all."""
    settle = steps_of("steady.settle_s", spec.settle_s, dt)
    return settle, settle + steps_of("steady.after_switch_s", spec.after_switch_s, dt)


def start(w: walker.Walker, cfgs: list[WalkerConfig], modes: tuple[str, ...], spec: SteadySpec):
    """``(p, s)``: the steady-state rollout's batch, every (config, mode) pair config-major (host
    arrays): parameters (:func:`params`) and the initial states (``walker.init_state``). Computed once per
    sweep: :func:`template` takes the states' shapes, :func:`run` starts from it."""
    p = params(w, cfgs, modes, spec)
    return p, engine.init_batch(w, p)


def params(w: walker.Walker, cfgs: list[WalkerConfig], modes: tuple[str, ...], spec: SteadySpec):
    """The steady-state rollout's parameters, every (config, mode) pair config-major (host arrays): the mode
    switched on after ``settle_s``, the end after ``after_switch_s`` more."""
    settle, total = _steps(spec, w.dt)
    n = len(cfgs) * len(modes)
    p = walker.params_from_configs([c for c in cfgs for _ in modes], list(modes) * len(cfgs), [settle * w.dt] * n,
                                   [total * w.dt] * n)
    return p.replace(delay_start=np.full(n, settle, np.int32)) if spec.delays_at_switch else p


def template(states, orbit_lag: int = 0) -> Steady:
    """A :class:`Steady` of the right shapes and dtypes but no simulation (zero states at step 0, no
    measured cycle), shaped as ``states`` (:func:`start`'s initial states or their shapes, or resumed steady
    states):
    what the sweep builds its batch from to compile the rollout before the steady states exist
    (``engine.precompile``). Its values mean nothing."""
    s = jax.tree_util.tree_map(lambda a: np.zeros(np.shape(a), a.dtype if hasattr(a, "dtype") else np.asarray(a).dtype),
                               states)
    n = int(np.shape(s.step)[0])
    nan = np.full(n, np.nan)
    return Steady(state=s, cycle_s=nan, change_pct=nan, strides_s=np.full((n, MAX_STRIDES), np.nan),
                  converged=np.zeros(n, bool), walking=np.zeros(n, bool), outcome=np.zeros(n, np.int32),
                  hc_step=np.zeros(n, np.int64), wall_s=0.0, info={}, orbit_state=(s,) * 3, orbit_lag=int(orbit_lag))


def _chunk(dt: float) -> int:
    """The steady walk's chunk, in steps (:data:`CHUNK_S`)."""
    return max(1, int(round(CHUNK_S / dt)))


def lags(orbit_lag: int) -> tuple[int, ...]:
    """The kept states' lags (steps after a right heel contact): the contact itself, and for early
    acceptance the three orbit references around ``orbit_lag``."""
    return (0,) + ((orbit_lag - 1, orbit_lag, orbit_lag + 1) if orbit_lag else ())


def compile_ahead(w: walker.Walker, batch, spec: SteadySpec, orbit_lag: int = 0,
                  unroll: int = 1) -> engine.Programs:
    """The steady-state rollout's program for :func:`start`'s ``batch``, compiling in a thread: pass it
    to :func:`run` as ``programs``. It is lowered now, on this thread (a sweep lowers its own programs
    only after it, so that their tracing does not slow the steady states' start). One plain chunk program
    serves every ``orbit_lag`` (the kept states are walked again with it)."""
    programs = engine.Programs(w, _chunk(w.dt), unroll=unroll)
    engine.compile_ahead(programs, *batch)
    return programs


def heel_contacts(recent: list, n_hc) -> tuple[list[np.ndarray], np.ndarray]:
    """Per case, the steps of every right heel contact seen by a walk whose kept states (the first one and
    each chunk end) held ``recent`` (each state's ``tally.hc_recent``, (n, TALLY_RECENT)), sorted; and (n,)
    bool, whether that is all of them: the last state's right-foot count ``n_hc`` ((n,)) agrees, so no chunk
    held more than :data:`TALLY_RECENT`."""
    recent = np.stack([np.asarray(r) for r in recent], 1)  # (n, kept states, TALLY_RECENT)
    hcs = [np.unique(r[r != NO_STEP]).astype(np.int64) for r in recent.reshape(recent.shape[0], -1)]
    return hcs, np.array([h.size == c for h, c in zip(hcs, np.asarray(n_hc))])


def _strides(hcs: list[np.ndarray], timed: np.ndarray, settle: int, dt: float,
             n_last: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per case: the stride durations after the switch (``(n, MAX_STRIDES)``, NaN padded), the mean of
    the last ``n_last`` (the cycle, s) and their largest consecutive change (% of the cycle); all NaN
    where not every heel contact was ``timed``."""
    n = len(hcs)
    strides = np.full((n, MAX_STRIDES), np.nan)
    cycle = np.full(n, np.nan)
    change = np.full(n, np.nan)
    for i, hc in enumerate(hcs):
        if not timed[i]:
            continue
        hc = hc[hc >= settle]  # heel contacts after the switch
        T = np.diff(hc) * dt
        strides[i, :min(T.size, MAX_STRIDES)] = T[:MAX_STRIDES]
        if T.size >= n_last:
            tail_T = T[-n_last:]
            cycle[i] = tail_T.mean()
            change[i] = 100 * np.max(np.abs(np.diff(tail_T))) / tail_T.mean()
    return strides, cycle, change


def _targets(hcs: list[np.ndarray], final_step: np.ndarray, lag: int) -> np.ndarray:
    """Per case, the step of the state kept ``lag`` steps after a right heel contact, as the step loop's
    snapshots kept it (``engine.chunk.case_step``): the latest state whose own latest contact is ``lag``
    steps back -- a contact at step k, its next one later than k + lag (a step-k contact's state has step
    k + 1), that state reached by the walk's end. Before any contact the latest contact counts as step
    -1 (so lag 0 keeps the first state, step 0); -1 where no state qualifies (the first state is kept)."""
    out = np.full(len(hcs), -1, np.int64)
    for i, hc in enumerate(hcs):
        hc = np.concatenate([[-1], hc])
        nxt = np.append(hc[1:], np.iinfo(np.int64).max)
        ok = hc[(hc + 1 + lag <= final_step[i]) & (nxt > hc + lag)]
        if ok.size:
            out[i] = ok[-1] + 1 + lag
    return out


def _starts(steps: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per case, the step to walk to (``target``; -1: its first state, step ``steps[:, 0]``) and the index
    of its latest kept state at or before it (``steps``: (n, kept states), the first state then each
    chunk end)."""
    goal = np.where(target < 0, steps[:, 0], target)
    at = np.array([np.flatnonzero(row <= g)[-1] for row, g in zip(steps, goal)])
    return goal, at


def _walk_to(w, p, kept, goal: np.ndarray, at: np.ndarray, chunk: int, unroll: int, programs) -> object:
    """Each case's state at step ``goal``, walked from its kept state ``at`` (``kept(k)``: the first state,
    then each chunk end, host arrays; at most one chunk), with the same program as the walk."""
    uniq = sorted(set(at.tolist()))  # (only the kept states some case starts from)
    pos = np.searchsorted(uniq, at)
    s0 = jax.tree_util.tree_map(lambda *xs: np.stack(xs)[pos, np.arange(len(at))], *(kept(k) for k in uniq))
    if np.array_equal(np.asarray(s0.step).astype(np.int64), goal):
        return s0
    p2 = p.replace(stop_step=goal.astype(np.asarray(p.stop_step).dtype))
    res = engine.rollout(w, p2, s0, chunk, chunk_steps=chunk, unroll=unroll, programs=programs)
    if not np.array_equal(np.asarray(res.state.step), goal):  # an ended case stops earlier: not the state asked
        raise RuntimeError(f"steady: walked to steps {np.asarray(res.state.step)}, asked {goal}")
    return res.state


def run(w: walker.Walker, cfgs: list[WalkerConfig], modes: tuple[str, ...], spec: SteadySpec,
        progress=None, orbit_lag: int = 0, unroll: int = 1, batch=None,
        programs: engine.Programs | None = None) -> Steady:
    """Steady states of every (config, mode) pair, config-major, in one batched rollout (``unroll``: see
    :func:`mjx_walker.engine.rollout`), and the states ``orbit_lag`` steps after the latest right heel
    contact. ``batch``: :func:`start`'s, if already computed; ``programs``: :func:`compile_ahead`'s."""
    dt = w.dt
    settle, total = _steps(spec, dt)
    p, s = batch if batch is not None else start(w, cfgs, modes, spec)
    chunk = _chunk(dt)
    own = programs is None
    if own:
        programs = engine.Programs(w, chunk, unroll=unroll)
    try:
        res = engine.rollout(w, p, s, total, chunk_steps=chunk, unroll=unroll, progress=progress,
                             programs=programs, chunk_states=True)
        t0 = time.perf_counter()
        first, cs = jax.tree_util.tree_map(np.asarray, s), res.chunk_states
        pick = lambda st: (st.step, st.tally.hc_recent)  # (what times the strides, of every kept state)
        few = [pick(first)] + cs.fields(pick)
        hcs, timed = heel_contacts([r for _, r in few], np.asarray(res.state.n_hc)[:, 0])
        final = np.asarray(res.state.step).astype(np.int64)
        steps = np.stack([np.asarray(st) for st, _ in few], 1).astype(np.int64)  # (case, kept state)
        # Each kept state is the latest of its lag: if the walk ended between them, the last comes from the
        # stride before (the same point of the orbit on a converged gait), but every one must be after the switch.
        starts = [_starts(steps, _targets(hcs, final, lag)) for lag in lags(orbit_lag)]
        cs.fetch(sorted({int(k) - 1 for _, at in starts for k in at if k > 0}))  # (those walked from, together)
        kept = lambda k: first if k == 0 else cs[k - 1]
        snap, *orbit = (_walk_to(w, p, kept, goal, at, chunk, unroll, programs) for goal, at in starts)
    finally:
        if own:
            programs.close(wait=False)
    info = dict(res.info, kept_states_s=time.perf_counter() - t0)
    outcome = np.asarray(res.state.outcome)
    walking = outcome == Outcome.WALKING
    orbit = tuple(orbit) if orbit_lag else (snap,) * 3
    first_ref = np.min([np.asarray(o.step) for o in (snap, *orbit)], axis=0)
    strides, cycle, change = _strides(hcs, timed, settle, dt, spec.strides)
    converged = walking & np.isfinite(change) & (change <= spec.tolerance_pct)
    hc_step = np.asarray(snap.last_hc)[:, 0]
    if np.any(walking & (np.asarray(snap.step) < settle)):
        raise ConfigError("steady: no right heel contact after the switch in some case; lengthen "
                          "steady.after_switch_s")
    if np.any(walking & (first_ref < settle)):
        raise ConfigError(f"steady: no state {orbit_lag * dt:g} s after a right heel contact since the switch in "
                          "some case; lengthen steady.after_switch_s or shorten acceptance.after_contact_s")
    return Steady(state=snap, cycle_s=cycle, change_pct=change, strides_s=strides, converged=converged,
                  walking=walking, outcome=outcome, hc_step=hc_step, wall_s=res.info["wall_s"] + info["kept_states_s"],
                  info=info, orbit_state=orbit, orbit_lag=int(orbit_lag), untimed=~timed)


def why_not_converged(steady: Steady, spec: SteadySpec) -> list:
    """Per case, why its steady state did not converge (None where it did): it fell or went unstable,
    its walk after the switch held fewer than ``spec.strides`` strides (the walk is too short for its
    cycle), or its last strides still differ by more than ``spec.tolerance_pct``."""
    out = []
    untimed = steady.untimed if steady.untimed is not None else np.zeros(len(steady.converged), bool)
    for conv, walking, change, bad in zip(steady.converged, steady.walking, steady.change_pct, untimed):
        if conv:
            out.append(None)
        elif not walking:
            out.append("it did not keep walking")
        elif bad:
            out.append(f"a stride shorter than {CHUNK_S / TALLY_RECENT:g} s could not be timed (more than "
                       f"{TALLY_RECENT} right heel contacts within {CHUNK_S:g} s)")
        elif not np.isfinite(change):
            out.append(f"fewer than {spec.strides} strides after the switch: lengthen steady.after_switch_s")
        else:
            out.append(f"its last {spec.strides} strides differ by {change:.2f} % > {spec.tolerance_pct:g} %")
    return out


def take(steady: Steady, idx) -> object:
    """The steady states of cases ``idx`` (host arrays), tallies started afresh."""
    s = jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], steady.state)
    return walker.restart(s)  # element-wise, on the host arrays (no device round trip)
