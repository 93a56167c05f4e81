"""Rollouts: ``lax.scan`` over :func:`mjx_walker.model.step`, single or ``vmap``-ped over cases.

A rollout runs ``n_records * record_every`` steps and samples a :class:`Record` every
``record_every`` steps. Long rollouts run as a host loop over jitted chunks, so they can report
progress (simulated seconds per wall second, ETA) without re-compiling: every chunk has the same
static shape. The state at the latest right heel contact is kept as a small :class:`Snapshot`, from
which :func:`state_from_snapshot` rebuilds a full state (the settled limit cycle later runs start from).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from . import model
from .contact import MIN_SWING_S
from .model import State, Walker, WalkerParams, pytree_dataclass


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class Snapshot:
    """The dynamic state without derived quantities (enough to restart a run exactly)."""

    qpos: Any
    qvel: Any
    phi: Any
    phi_hat: Any
    in_contact: Any
    touching: Any
    anchor: Any
    step: Any

    @staticmethod
    def of(s: State) -> "Snapshot":
        return Snapshot(qpos=s.data.qpos, qvel=s.data.qvel, phi=s.phi, phi_hat=s.phi_hat,
                        in_contact=s.in_contact, touching=s.touching, anchor=s.anchor, step=s.step)


def state_from_snapshot(w: Walker, p: WalkerParams, snap: Snapshot) -> State:
    """A fresh state (step 0, no events yet) at the snapshot's physical state."""
    s = model.init_state(w, p)
    d = s.data.replace(qpos=snap.qpos.astype(s.data.qpos.dtype), qvel=snap.qvel.astype(s.data.qvel.dtype))
    d = mjx.fwd_position(w.mjx_model, d)
    x = snap.qpos[w.index.root_qpos[0]] if w.index.has_root else s.stall_x
    return s.replace(data=d, phi=snap.phi.astype(s.phi.dtype), phi_hat=snap.phi_hat.astype(s.phi.dtype),
                     in_contact=snap.in_contact, touching=snap.touching, anchor=snap.anchor.astype(s.anchor.dtype),
                     stall_x=jnp.asarray(x, s.stall_x.dtype))


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class Record:
    """One trajectory sample (leading axis: samples). Units as in :class:`mjx_walker.model.State`.

    Attributes:
      step: () int32; qpos: (nq,); qvel: (nv,); phi, phi_hat: (2,) rad; grf: (2, 2) N (x, z per foot);
      act: (2, 9); in_contact: (2,) bool; outcome: () int32; n_touchdown, n_liftoff,
      last_touchdown, last_liftoff: (2,) int32; points: (13, 3) m, the world positions of
      hat_top, hip, then per leg (right, left) knee, ankle, heel, toe... in the order of
      :data:`POINTS`.
    """

    step: Any
    qpos: Any
    qvel: Any
    phi: Any
    phi_hat: Any
    grf: Any
    act: Any
    in_contact: Any
    outcome: Any
    n_touchdown: Any
    n_liftoff: Any
    last_touchdown: Any
    last_liftoff: Any
    points: Any


POINTS = ("hat_top", "hip", "knee_r", "ankle_r", "heel_r", "toe_r", "knee_l", "ankle_l", "heel_l", "toe_l")


def _points(w: Walker, p: WalkerParams, s: State):
    d = s.data
    idx = w.index
    hip = d.xpos[idx.hat_body]
    top = hip + d.xmat[idx.hat_body] @ jnp.array([0.0, 0.0, w.hat_length], hip.dtype)
    sole = model._sole_points_world(w, p, d)  # (2, 4, 3)
    out = [top, hip]
    for leg in range(2):
        out += [d.xpos[idx.shank_body[leg]], d.xpos[idx.foot_body[leg]], sole[leg, 0], sole[leg, 3]]
    return jnp.stack(out)


def _record(w: Walker, p: WalkerParams, s: State, lean: bool = False) -> Record:
    empty = jnp.zeros((0,), s.grf.dtype)
    return Record(step=s.step, qpos=s.data.qpos, qvel=empty if lean else s.data.qvel, phi=s.phi,
                  phi_hat=s.phi_hat, grf=s.grf, act=empty if lean else s.act, in_contact=s.in_contact,
                  outcome=s.outcome, n_touchdown=s.n_touchdown, n_liftoff=s.n_liftoff,
                  last_touchdown=s.last_touchdown, last_liftoff=s.last_liftoff,
                  points=empty if lean else _points(w, p, s))


def make_chunk(w: Walker, n_records: int, record_every: int, batched: bool = False, lean: bool = False):
    """A jitted function ``(p, s, snap) -> (s, snap, records)`` running ``n_records * record_every`` steps.

    ``snap`` is updated to the state just after every right heel contact (a touchdown after at least
    ``contact.MIN_SWING_S`` in the air; the snapshot holds the state at the step it was detected).
    With ``batched``, all arguments carry a leading case axis. ``lean`` records drop qvel, activations and stick-figure points (for searches).
    """

    min_swing = int(round(MIN_SWING_S / w.dt))

    def inner(p, carry):
        s, snap = carry
        s = model.step(w, p, s)
        swing = (s.last_liftoff[0] < 0) | (s.last_touchdown[0] - s.last_liftoff[0] >= min_swing)
        hc = (s.last_touchdown[0] == s.step - 1) & swing
        snap = jax.tree_util.tree_map(lambda a, b: jnp.where(hc, a, b), Snapshot.of(s), snap)
        return s, snap

    def chunk(p, s, snap):
        def outer(carry, _):
            carry = jax.lax.fori_loop(0, record_every, lambda i, c: inner(p, c), carry)
            return carry, _record(w, p, carry[0], lean)
        (s, snap), rec = jax.lax.scan(outer, (s, snap), None, length=n_records)
        return s, snap, rec

    return jax.jit(jax.vmap(chunk) if batched else chunk)


@dataclasses.dataclass
class Progress:
    """Prints cases done, simulated seconds per wall second and ETA to stderr."""

    total_s: float
    n_cases: int = 1
    label: str = "walk"
    stream: Any = sys.stderr
    _t0: float = dataclasses.field(default_factory=time.perf_counter)

    def __call__(self, sim_s: float, cases_done: int | None = None) -> None:
        wall = time.perf_counter() - self._t0
        rate = sim_s * self.n_cases / max(wall, 1e-9)
        eta = (self.total_s - sim_s) * self.n_cases / max(rate, 1e-9)
        done = f" cases ended {cases_done}/{self.n_cases}" if cases_done is not None else ""
        print(f"[{self.label}] {sim_s:7.1f}/{self.total_s:.1f} s simulated{done}  "
              f"{rate:8.2f} sim-s/wall-s  ETA {eta:6.0f} s", file=self.stream, flush=True)


def run(w: Walker, p: WalkerParams, s: State, seconds: float, record_interval_s: float,
        chunk_s: float = 1.0, progress: Callable[[float], None] | None = None,
        stop_when_done: bool = True):
    """Run one case for ``seconds``; returns (final state, snapshot, records as numpy dict).

    Runs as jitted chunks of ``chunk_s``; stops early once the case has fallen or gone unstable
    (``stop_when_done``): the remaining steps would only repeat the frozen state.
    """
    every = max(1, int(round(record_interval_s / w.dt)))
    total_rec = max(1, int(round(seconds / (every * w.dt))))
    n_chunks = max(1, int(np.ceil(seconds / chunk_s)))
    while total_rec % n_chunks:  # equal chunks (one compile) that add up to the requested duration
        n_chunks += 1
    n_rec = total_rec // n_chunks
    steps_per_chunk = n_rec * every
    fn = make_chunk(w, n_rec, every)
    snap = Snapshot.of(s)
    recs = []
    for k in range(n_chunks):
        s, snap, rec = fn(p, s, snap)
        recs.append(jax.device_get(rec))
        sim_s = (k + 1) * steps_per_chunk * w.dt
        if progress is not None:
            progress(min(sim_s, seconds))
        if stop_when_done and int(s.outcome) != model.Outcome.WALKING:
            break
    records = {f.name: np.concatenate([np.asarray(getattr(r, f.name)) for r in recs])
               for f in dataclasses.fields(Record)}
    return s, snap, records
