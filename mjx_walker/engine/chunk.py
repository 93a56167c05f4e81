"""One jitted chunk of a batch: ``chunk_steps`` steps of every case (``vmap`` of the model's step inside
a ``lax.fori_loop``, or a ``lax.scan`` when samples are recorded), with what it records and the
states it snapshots after each right heel contact."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

from mjx_walker.model import walker
from mjx_walker.model.state import State, WalkerParams
from mjx_walker.model.step import step as step_fn


@dataclasses.dataclass(frozen=True)
class Recorder:
    """What a rollout samples: ``fn(w, p, s) -> pytree`` every ``every`` steps.

    Only chunks that end after ``from_step`` (absolute step of the first case) are kept, and only the
    cases ``cases`` (indices into the batch; None: all) come back to the host.
    """

    every: int
    fn: Callable[[walker.Walker, WalkerParams, State], Any]
    from_step: int = 0
    cases: Any = None


def lean_sample(w: walker.Walker, p: WalkerParams, s: State) -> dict:
    """Enough for gait metrics: positions, phases, forces, contact bookkeeping, outcome."""
    return dict(step=s.step, qpos=s.qpos, phi=s.phi, phi_hat=s.phi_hat, grf=s.grf, in_contact=s.in_contact,
                outcome=s.outcome, n_touchdown=s.n_touchdown, n_liftoff=s.n_liftoff,
                last_touchdown=s.last_touchdown, last_liftoff=s.last_liftoff)


def full_sample(w: walker.Walker, p: WalkerParams, s: State) -> dict:
    """Everything the ``walk`` outputs need: the lean sample plus qvel, activations and stick points."""
    return dict(lean_sample(w, p, s), qvel=s.qvel, act=s.act, points=walker.stick_points(w, p, s.qpos))


def case_step(w: walker.Walker, lags: tuple[int, ...] = ()):
    """``(p, s, snap) -> (s, snap)`` of one case: one step, and each snapshot of ``snap`` updated where
    the case is ``lags[k]`` steps past its latest right heel contact. The one-case function that both
    backends batch (``vmap`` here, lane vectors in ``kernel``)."""
    def one(p, s, snap):
        s = step_fn(w, p, s)
        if lags:
            since = s.step - 1 - s.last_hc[0]  # steps since the latest right heel contact
            snap = tuple(jax.tree_util.tree_map(lambda a, b: jnp.where(since == lag, a, b), s, sn)
                         for lag, sn in zip(lags, snap))
        return s, snap
    return one


def make_chunk(w: walker.Walker, chunk_steps: int, recorder: Recorder | None = None, lags: tuple[int, ...] = (),
               unroll: int = 1):
    """``(p, s, snap) -> (s, snap, records)`` for a batch: ``chunk_steps`` steps of every case.

    Records have shape (batch, chunk_steps / every, ...). ``snap`` is a tuple of states, the k-th updated
    ``lags[k]`` steps after every right heel contact (lag 0: just after it); with no lags it is passed
    through (may be None).
    """
    if recorder is not None and chunk_steps % recorder.every:
        raise ValueError(f"chunk of {chunk_steps} steps is not a multiple of the record interval {recorder.every}")

    vone = jax.vmap(case_step(w, lags))

    def chunk(p, s, snap):
        if recorder is None:
            s, snap = jax.lax.fori_loop(0, chunk_steps, lambda i, c: vone(p, *c), (s, snap), unroll=unroll)
            return s, snap, None

        def outer(c, _):
            c = jax.lax.fori_loop(0, recorder.every, lambda i, c: vone(p, *c), c, unroll=min(unroll, recorder.every))
            return c, jax.vmap(lambda q, x: recorder.fn(w, q, x))(p, c[0])

        (s, snap), rec = jax.lax.scan(outer, (s, snap), None, length=chunk_steps // recorder.every)
        return s, snap, jax.tree_util.tree_map(lambda r: jnp.swapaxes(r, 0, 1), rec)

    return chunk


def snapshot_lags(snapshot) -> tuple[int, ...]:
    """The lags (steps after a right heel contact) of a ``snapshot`` argument: True is (0,)."""
    if isinstance(snapshot, tuple):
        if not snapshot or any(int(k) != k or k < 0 for k in snapshot):
            raise ValueError(f"snapshot lags {snapshot}: non-negative whole steps")
        return tuple(int(k) for k in snapshot)
    return (0,) if snapshot else ()


def default_chunk(steps: int, dt: float, recorder: Recorder | None = None) -> int:
    """A rollout's chunk when none is given: about 1 s of simulated time, whole record intervals, dividing
    ``steps`` into whole chunks (:func:`chunking`)."""
    return chunking(steps, int(round(1.0 / dt)), recorder.every if recorder else 1)[0]


def chunking(total_steps: int, target_steps: int, record_every: int = 1) -> tuple[int, int]:
    """(chunk_steps, n_chunks) with chunk_steps * n_chunks == total_steps, chunks near ``target_steps``
    and a multiple of ``record_every`` (total_steps must be a multiple of it)."""
    if total_steps % record_every:
        raise ValueError(f"{total_steps} steps is not a multiple of the record interval {record_every} steps")
    units = total_steps // record_every
    n = max(1, int(round(total_steps / max(target_steps, 1))))
    while units % n:
        n += 1
    return total_steps // n, n
