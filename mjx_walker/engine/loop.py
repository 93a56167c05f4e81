"""The batched engine: every command's rollouts (walk, modes, ablate, calibrate, sweep, response, bench).

Cases are pytrees with a leading case axis: parameters :class:`~mjx_walker.state.WalkerParams` and
states :class:`~mjx_walker.state.State`. :func:`rollout` advances them as a host loop over jitted
chunks of ``chunk_steps`` steps (one compile per batch shape), each chunk ``vmap(step)`` inside a
``lax.fori_loop`` (or a ``lax.scan`` when samples are recorded). Between chunks it can

- stop: every case has ended (a latched outcome or its own ``stop_step``); ended cases are frozen;
- record: a :class:`Recorder` says what to sample every ``every`` steps (``None``: nothing, the sweeps'
  summaries live in the state's tally);
- snapshot: keep each case's state at its latest right heel contact (the steady state later runs
  start from), or with ``snapshot=(0, k, ...)`` one state per lag: the latest state k steps after a
  right heel contact (the reference the early acceptance compares a pushed case with);
- compact (``compact=True``): gather the cases still running into a smaller batch (sizes halve, so at
  most log2(B) shapes are compiled) so ended cases cost nothing further; with the fused backend
  (``sim.backend = "pallas"``) the batch keeps its size and its cases are reordered on the device,
  the running ones first, so one program serves the whole rollout and the kernel's blocks of ended
  cases stop (``engine.kernel``);
- queue ahead: with the fused backend, a rollout launches each chunk before waiting for the one before it,
  so the host's work between chunks (outcomes, records, progress, the reorder, checkpoints) runs beside
  the device's; a reorder decided on one chunk's outcomes applies to the chunk queued behind it;
- checkpoint: save the whole batch to a file every ``checkpoint_s`` of wall time and on Ctrl-C /
  SIGTERM; ``rollout(..., checkpoint=path, resume=True)`` continues from it and ends with the same arrays as an
  uninterrupted run (same chunks, same batch shapes; with the fused backend's reorder a case may sit in
  another lane, which changes none of its results);
- report progress (:mod:`mjx_walker.progress`).

The case axis is sharded over all local devices with ``jax.sharding`` (one device: no sharding);
batches are padded to a multiple of the device count. On CPU, a program that still calls LAPACK
(``sim.jacobian = "dense"``) is run in blocks of at most :data:`CPU_SAFE_BLOCK` cases: jaxlib 0.10's
batched LAPACK kernels block the XLA intra-op thread pool they run on and deadlock large batches
(docs/performance.md, "The CPU hang").
"""

from __future__ import annotations

import dataclasses
import functools
import math
import signal
import time
import types
import warnings
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_walker.engine import checkpoint as ckpt_mod
from mjx_walker.engine.chunk import Recorder, default_chunk, snapshot_lags
from mjx_walker.engine.devices import CPU_SAFE_BLOCK, Devices, pad_to, plan, take
from mjx_walker.engine.programs import Programs, ahead_args, has_lapack, in_place
from mjx_walker.model import walker
from mjx_walker.model.state import State, WalkerParams, done


class ChunkStates:
    """Every case's state after each chunk of a rollout (``rollout(chunk_states=True)``), kept on the
    device as the chunks left them and fetched only as asked: ``states[k]`` is chunk k's state (host
    arrays, case axis first, cached), :meth:`fields` some of every chunk's leaves. (A steady walk needs a
    few leaves of every chunk end and whole states of two or three: fetching every state took one
    transfer a leaf a chunk, thousands.)"""

    def __init__(self, trees: list, n: int):
        self._trees, self._n, self._host = trees, n, {}

    def __len__(self) -> int:
        return len(self._trees)

    def __getitem__(self, k: int):
        return self.fetch([k])[0]

    def fetch(self, ks) -> list:
        """The states of chunks ``ks`` (host arrays), those not fetched yet fetched together."""
        ks = [range(len(self))[k] for k in ks]
        need = sorted(set(ks) - set(self._host))
        for k, tree in zip(need, jax.device_get([self._trees[k] for k in need])):
            self._host[k] = take(tree, np.arange(self._n))
        return [self._host[k] for k in ks]

    def fields(self, pick) -> list:
        """``pick(state)`` (a pytree of some of its leaves) of every chunk's state, as host arrays."""
        got = jax.device_get([pick(t) for t in self._trees])
        return [jax.tree_util.tree_map(lambda x: np.asarray(x)[:self._n], g) for g in got]


@dataclasses.dataclass
class RolloutResult:
    """Host (numpy) results of :func:`rollout`, in the input's case order.

    Attributes:
      state: final :class:`State` (case axis first); snapshot: state at each case's latest right heel
        contact (or None); records: dict of arrays (case, sample, ...) or None; info: timings and counts
        (``compile_s``, ``run_s``, ``wall_s``, ``chunks``, ``compactions``, ``steps_computed`` (case-steps the device
        stepped, padding and frozen cases included), ``steps_decided`` (case-steps the cases needed),
        ``batch_sizes``, ``devices``, ``blocks``, ``resumed_at_chunk``, ``queued_ahead`` (chunks launched before
        the host waited for the one before), ``dropped`` (1 where the last of them was dropped unread: every
        case had ended)); chunk_states: with
        ``chunk_states=True``, the state after each chunk (:class:`ChunkStates`), else None.
    """

    state: Any
    snapshot: Any
    records: dict | None
    info: dict
    chunk_states: ChunkStates | None = None


def _ended(host_p: WalkerParams, cur_idx: np.ndarray, bs: State) -> tuple[np.ndarray, np.ndarray]:
    """``(ended, step)`` of the current bucket, on the host: :func:`~mjx_walker.state.done` from its
    three fields fetched and the stop steps already there (on the device, as eager ops, each new bucket
    shape compiled three small programs first: about 0.13 s per bucket), and the step fetched with them."""
    o, st, acc = (np.asarray(x) for x in jax.device_get((bs.outcome, bs.step, bs.accepted)))
    ended = done(types.SimpleNamespace(stop_step=np.asarray(host_p.stop_step)[cur_idx]),
                 types.SimpleNamespace(outcome=o, step=st, accepted=acc))
    return np.asarray(ended), st


class _HostBatch:
    """The whole batch lives on the host; only the current bucket (the cases still running, ``cur_idx``,
    of which the first ``n_valid`` are real cases and the rest filler copies) is on the device.
    Compaction and checkpoints are numpy gathers and scatters (no device-side recompiles)."""

    def __init__(self, p, s, lags: tuple, B: int, Bp: int, devices: Devices, info: dict):
        self.p = jax.tree_util.tree_map(np.asarray, jax.device_get(p))
        self.s = jax.tree_util.tree_map(lambda x: np.array(x, copy=True), jax.device_get(s))
        if Bp != B:  # pad with copies of the last case (their results are dropped)
            pad = np.concatenate([np.arange(B), np.full(Bp - B, B - 1)])
            self.p, self.s = take(self.p, pad), take(self.s, pad)
        self.snap = tuple(jax.tree_util.tree_map(lambda x: np.array(x, copy=True), self.s) for _ in lags) or None
        self.cur_idx = np.arange(Bp)
        self.n_valid = Bp
        self.dev = devices
        self.info = info
        self.permute = None  # the in-place reorder's program, compiling ahead (a future; see ahead_permute)

    def ahead_permute(self, bp, bs, bsn) -> None:
        """Compile the in-place reorder's program for this bucket in a thread, beside the first chunks (its
        first use compiled it on the spot: about 0.8 s of one chunk on an H100 host)."""
        import concurrent.futures

        from mjx_walker.engine.programs import _LOWERING

        order = self.dev.put(np.arange(len(self.cur_idx), dtype=np.int32))

        def make():
            try:
                with _LOWERING:  # (one lowering at a time in the process: see programs._LOWERING)
                    lowered = _permute.lower(bp, bs, bsn, order)
                return lowered.compile()
            except Exception:  # noqa: BLE001 - compiled ahead only to save time: the reorder compiles it itself
                return _permute

        pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="mjx-walker-permute")
        self.permute = pool.submit(make)
        pool.shutdown(wait=False)

    def upload(self):
        """The current bucket's ``(p, s, snapshot)`` on the devices."""
        t0 = time.perf_counter()
        idx, put = self.cur_idx, self.dev.put
        out = (put(take(self.p, idx)), put(take(self.s, idx)),
               put(take(self.snap, idx)) if self.snap is not None else None)
        self.info["transfer_s"] += time.perf_counter() - t0
        return out

    def scatter_back(self, bs, bsn, order: tuple | None = None) -> None:
        """Write a bucket's states (and snapshots) back into the whole batch: the current bucket's, or those of the
        bucket ``order = (cur_idx, n_valid)`` (a finished chunk's, where the bucket has been reordered since)."""
        t0 = time.perf_counter()
        cur_idx, n_valid = order if order is not None else (self.cur_idx, self.n_valid)
        valid = cur_idx[:n_valid]
        for full, part in ((self.s, bs), (self.snap, bsn)):
            if full is None:
                continue
            for f, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(jax.device_get(part))):
                f[valid] = np.asarray(b)[:n_valid]
        self.info["transfer_s"] += time.perf_counter() - t0

    def compact(self, ended: np.ndarray, target: int) -> None:
        """Make the current bucket the cases still running, filled up to ``target`` rows."""
        rows = self.cur_idx[:self.n_valid]
        active = rows[~ended[:self.n_valid]]
        filler = rows[ended[:self.n_valid]][:1]
        if filler.size == 0:  # nothing ended among the real rows: any row fills (dropped)
            filler = self.cur_idx[:1]
        self.cur_idx = np.concatenate([active, np.repeat(filler, target - len(active))])
        self.n_valid = len(active)

    def reorder(self, ended: np.ndarray, bp, bs, bsn):
        """The one bucket of the fused backend with the cases that ``ended`` says are running first: a
        permutation on the devices, queued behind the work that makes ``bs`` (the bucket keeps every case, ended
        ones frozen at its end, so nothing goes back to the host). The rollout saves a finished chunk with the
        order it was in (``order``), so ``cur_idx`` is the permuted one at once."""
        t0 = time.perf_counter()
        order = np.concatenate([np.flatnonzero(~ended), np.flatnonzero(ended)])
        fn = self.permute.result() if self.permute is not None else _permute
        out = self.dev.fix(fn(bp, bs, bsn, self.dev.put(order.astype(np.int32))))
        self.cur_idx = self.cur_idx[order]
        self.info["transfer_s"] += time.perf_counter() - t0
        return out

    def save(self, path: Path, fingerprint: str, k: int, order: tuple | None = None) -> None:
        """Save the whole batch after chunk ``k`` with its bucket ``order = (cur_idx, n_valid)`` (None: the
        current one)."""
        cur_idx, n_valid = order if order is not None else (self.cur_idx, self.n_valid)
        ckpt_mod.save(path, fingerprint, self.s, self.snap, cur_idx, n_valid, k)

    def restore(self, saved: dict) -> int:
        """Continue from a loaded checkpoint; returns the chunk it was saved after."""
        self.s, self.snap = saved["state"], saved["snapshot"]
        self.cur_idx, self.n_valid = saved["cur_idx"], saved["n_valid"]
        return saved["chunk"]


@jax.jit
def _take_cases(records, cases):
    """The recorded cases' rows of a chunk's records, in one program (indexing each leaf on its own was one
    transfer and one dispatch a leaf: about 20 ms a chunk for a calibration's eleven)."""
    return jax.tree_util.tree_map(lambda x: jnp.take(x, cases, axis=0), records)


@jax.jit
def _permute(p, s, snap, order):
    """The batch's cases in ``order`` (on the device)."""
    n = order.shape[0]
    return jax.tree_util.tree_map(lambda x: jnp.take(x, order, axis=0) if x.ndim and x.shape[0] == n else x,
                                  (p, s, snap))


class _Stepper:
    """Runs one chunk of a bucket: its compiled program (once per bucket size), and on CPU, where the
    program calls LAPACK, in blocks of at most :data:`CPU_SAFE_BLOCK` cases (jaxlib 0.10's batched LAPACK
    kernels deadlock the intra-op thread pool on large batches)."""

    def __init__(self, programs: Programs, dev: Devices, max_block: int | None, info: dict):
        self.programs, self.dev, self.max_block, self.info = programs, dev, max_block, info
        self.compiled: dict[int, tuple] = {}

    def _get(self, pb, sb, snb, foreseen: bool = True):
        n = int(np.shape(sb.step)[0])
        if n not in self.compiled:
            t0 = time.perf_counter()
            fn, lowered = self.programs.get((pb, sb, snb), foreseen)
            self.info["compile_s"] += time.perf_counter() - t0
            self.compiled[n] = (fn, self.dev.cpu and has_lapack(lowered))
        return self.compiled[n]

    def __call__(self, pb, sb, snb):
        n = int(np.shape(sb.step)[0])
        block = self.max_block
        if block is None and self.dev.cpu and n > CPU_SAFE_BLOCK:
            # Lower once at full size only to learn whether LAPACK is in the program.
            fn, lapack = self._get(pb, sb, snb)
            if not lapack:
                return fn(pb, sb, snb)
            block = CPU_SAFE_BLOCK
        if block is None or n <= block:
            return self._get(pb, sb, snb)[0](pb, sb, snb)
        block = pad_to(block, self.dev.n)
        self.info["blocks"] = max(self.info["blocks"], int(math.ceil(n / block)))
        outs = []
        put = self.dev.put
        for a in range(0, n, block):
            idx = np.arange(a, a + block).clip(max=n - 1)
            bp_, bs_ = put(take(pb, idx)), put(take(sb, idx))
            bsn_ = put(take(snb, idx)) if snb is not None else None
            outs.append(self._get(bp_, bs_, bsn_, foreseen=False)[0](bp_, bs_, bsn_))
        keep = lambda parts: jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:n], *parts)
        return keep([o[0] for o in outs]), (keep([o[1] for o in outs]) if snb is not None else None), \
            (keep([o[2] for o in outs]) if outs[0][2] is not None else None)


class _SigtermAsInterrupt:
    """While checkpointing, a kill (SIGTERM) is handled like Ctrl-C: save, then stop."""

    def __init__(self, active: bool):
        self.active, self.old = active, None

    def __enter__(self):
        if self.active:
            def _term(signum, frame):
                raise KeyboardInterrupt
            try:
                self.old = signal.signal(signal.SIGTERM, _term)
            except ValueError:  # not the main thread
                self.old = None
        return self

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)


def _programs_for(w, programs: Programs | None, setup: tuple) -> tuple[Programs, bool]:
    """The rollout's programs, and whether it owns them (then it closes them at its end)."""
    if programs is None:
        return Programs(w, *setup), True
    if programs.setup != setup or programs.w is not w:
        raise ValueError(f"programs were made for another walker or for (chunk_steps, recorder, lags, unroll) = "
                         f"{programs.setup}, not {setup}")
    return programs, False


def _new_info(devices: Devices, k0: int, t_wall: float) -> dict:
    return {"compile_s": 0.0, "run_s": 0.0, "chunks": 0, "steps_computed": 0, "batch_sizes": [],
            "devices": [str(d) for d in devices.devices], "blocks": 1, "resumed_at_chunk": k0,
            "transfer_s": 0.0, "chunk_run_s": [], "active_per_chunk": [], "start_t": t_wall, "chunk_end_t": [],
            "compactions": 0, "chunk_phases": [], "queued_ahead": 0, "dropped": 0}


def _note_chunk(info: dict, run_s: float, n: int, chunk_steps: int) -> None:
    """Account a finished chunk of ``n`` cases that stepped ``run_s`` s (its compile timed apart)."""
    info["run_s"] += run_s
    info["chunk_run_s"].append(round(run_s, 4))
    info["chunk_end_t"].append(time.perf_counter())  # (perf_counter s: a sweep's timeline)
    info["chunks"] += 1
    info["steps_computed"] += n * chunk_steps
    info["batch_sizes"].append(n)


def _phases(*marks: float) -> tuple:
    """Where a chunk's wall time went (s), between its marks: the call (its launch, or a compile waited for; queued
    ahead, also the launch of the chunk behind it and the records' gather), the wait for its outcome, the host's
    bookkeeping and progress, compaction or checkpoint. (Queued ahead, the device works through the host's
    phases too: ``run_s`` counts the host's wall, not the device's.)"""
    return tuple(round(b - a, 4) for a, b in zip(marks[:-1], marks[1:]))


def _scattered(ended: np.ndarray, n_active: int) -> bool:
    """Whether the fused kernel's running cases would fill at most half as many blocks of its cases put
    first as they touch where they are (then the rollout reorders its one bucket in place: blocks whose
    cases have all ended stop stepping, ``engine.kernel``, so fewer blocks hold the GPU's work)."""
    from mjx_walker.engine.kernel import default_block

    blk = default_block(len(ended))
    touched = len(np.unique(np.flatnonzero(~ended) // blk))
    return 2 * max(1, -(-n_active // blk)) <= touched


def _progress_info(B, hb: _HostBatch, ended, run, step_now, start_step, need, w, k, n_chunks, n_now) -> dict:
    """What the progress callback gets after a chunk: cases, ended, case-steps done of the total."""
    valid = hb.cur_idx[:hb.n_valid]
    work = need.copy()  # an ended case's work is done
    steps_now = step_now.astype(np.int64)[:hb.n_valid][run]
    work[valid[run]] = np.minimum(steps_now - start_step[valid[run]], need[valid[run]])
    return {"cases": B, "ended": int(B - run.sum()), "steps_done": int(work[:B].sum()),
            "steps_total": int(need[:B].sum()), "dt": w.dt, "chunk": k, "chunks": n_chunks, "batch": n_now}


def _finish(hb: _HostBatch, B: int, snapshot, recorder, records: list, info: dict,
            chunk_states: list | None) -> RolloutResult:
    state = take(hb.s, np.arange(B))
    snap = take(hb.snap, np.arange(B)) if hb.snap is not None else None
    if snap is not None and not isinstance(snapshot, tuple):  # snapshot=True: the one state itself
        snap = snap[0]
    recs = None
    if records:
        n_rec = B if recorder.cases is None else len(recorder.cases)
        recs = {k_: np.concatenate([np.asarray(r[k_]) for r in records], axis=1)[:n_rec] for k_ in records[0]}
    return RolloutResult(state=state, snapshot=snap, records=recs, info=info, chunk_states=chunk_states)


def rollout(w: walker.Walker, p: WalkerParams, s: State, steps: int, *, chunk_steps: int | None = None,
            recorder: Recorder | None = None, snapshot=False, compact: bool = False,
            progress=None, checkpoint: str | Path | None = None, checkpoint_s: float = 30.0,
            resume: bool = False, fingerprint: str = "", max_block: int | None = None, devices=None,
            stop_when_done: bool = True, interrupt_after_chunks: int | None = None,
            min_bucket: int | None = None, unroll: int = 1, precompile: bool = False,
            programs: Programs | None = None, chunk_states: bool = False,
            queue_ahead: bool | None = None) -> RolloutResult:
    """Advance a batch of cases by up to ``steps`` steps (see module docstring).

    Args:
      w: the compiled walker every case shares; p, s: batched parameters and states (case axis first).
      steps: steps to run at most (rounded up to whole chunks; cases stop at their own ``stop_step``).
      chunk_steps: steps per jitted call (None: about 1 s of simulated time, dividing ``steps`` into whole
        chunks of whole record intervals; see :func:`default_chunk`).
      recorder: what to sample (None: nothing); snapshot: keep the latest right-heel-contact state
        (True), or a tuple of states, the latest ``lag`` steps after one, per lag (a tuple of ints).
      compact: shrink the batch to the cases still running between chunks (not with a recorder).
      progress: ``callable(info_dict)`` after every chunk (see :class:`mjx_walker.engine.progress.Bar`).
      checkpoint: file to save the batch to (and to resume from with ``resume``); ``fingerprint``
        must match on resume (it names the inputs that produced the saved batch).
      max_block: at most this many cases per call (None: all; on CPU with LAPACK calls: 256).
      devices: devices to shard the case axis over (default: all local devices).
      min_bucket: compaction never shrinks the batch below this many cases (None or 0: ``MIN_BUCKET``).
      unroll: steps per iteration of the device loop (``lax.fori_loop(unroll=...)``).
      precompile: compile the program of every batch size the rollout can reach (with ``compact``, every
        bucket) at the start, side by side in threads, so the smaller buckets compile while the first
        runs (``info["compile_s"]`` is then the wall time spent waiting for compiles,
        ``info["compile_work_s"]`` the compiles' own sum).
      programs: a :class:`Programs` of this rollout's setup, possibly compiling ahead already (e.g.
        started before the steady states were run); None: a fresh one.
      chunk_states: keep every case's state after each chunk (``RolloutResult.chunk_states``; a small
        batch's: the steady states. Not with ``compact`` or a checkpoint).
      queue_ahead: launch each chunk before waiting for the one before it (None: with the fused backend; with
        the XLA backend True is refused with ``compact``, whose host-side gathers need the chunk before).
      interrupt_after_chunks: for tests, raise KeyboardInterrupt after this many chunks.
    Returns:
      :class:`RolloutResult`.
    """
    if (recorder is not None or chunk_states) and (compact or checkpoint is not None):
        raise ValueError("recorded rollouts (a recorder, chunk states) are neither compacted nor checkpointed")
    if queue_ahead and compact and not in_place(w):
        raise ValueError("queue_ahead with compact: only with the fused backend (the XLA backend's compaction gathers "
                         "the cases still running on the host, from the chunk before)")
    t_wall = time.perf_counter()
    if chunk_steps is None:
        chunk_steps = default_chunk(steps, w.dt, recorder)
    B = int(np.shape(s.step)[0])
    fused = in_place(w)
    pl = plan(B, devices, min_bucket, single=fused)
    lags = snapshot_lags(snapshot)
    info = _new_info(pl.devices, 0, t_wall)
    hb = _HostBatch(p, s, lags, B, pl.Bp, pl.devices, info)
    n_chunks = int(math.ceil(steps / chunk_steps))
    start_step = np.asarray(hb.s.step).astype(np.int64)
    stop_step = np.minimum(np.asarray(hb.p.stop_step).astype(np.int64), start_step + n_chunks * chunk_steps)
    need = np.maximum(stop_step - start_step, 0)
    ckpt = Path(checkpoint) if checkpoint is not None else None
    k = k0 = 0
    if resume and ckpt is not None and ckpt.is_file():
        k = k0 = info["resumed_at_chunk"] = hb.restore(ckpt_mod.load(ckpt, fingerprint, hb.s, hb.snap))
    programs, own_programs = _programs_for(w, programs, (chunk_steps, recorder, lags, unroll))
    programs.fix_constants(hb.p)  # the fused kernel's constants (or the check of them), from the host batch
    misses0 = programs.misses
    stepper = _Stepper(programs, pl.devices, max_block, info)
    if precompile:  # every bucket this rollout can reach (the current one first), compiled side by side
        reach = [sz for sz in pl.sizes if sz <= len(hb.cur_idx)] if compact else [len(hb.cur_idx)]
        programs.ahead(ahead_args(hb.p, hb.s, hb.snap, reach, pl.devices, max_block))
    bp, bs, bsn = hb.upload()
    if compact and fused:
        hb.ahead_permute(bp, bs, bsn)
    records = []
    kept = [] if chunk_states else None  # (no compaction: the bucket's rows are the cases, in order)
    # With the fused backend each chunk is queued behind the one running before the host waits for that one: the
    # device never waits for the host's bookkeeping between chunks (outcomes, records, progress, the reorder's
    # decision, checkpoints). A reorder decided on a chunk's outcomes is applied to the chunk queued behind it (the
    # cases that chunk ended are still frozen: each case's results are those of its own lane, wherever it is). A
    # chunk queued after every case has ended is dropped unread (its blocks stop at once).
    ahead = fused if queue_ahead is None else queue_ahead
    rec_cases = np.asarray(recorder.cases, np.int32) if recorder is not None and recorder.cases is not None else None
    pending = None
    # the last finished chunk: its state, snapshots, the bucket order they are in, and its count (what a
    # checkpoint, an interrupt and the end save: the chunk queued behind it may be reordered already)
    done = (bs, bsn, (hb.cur_idx, hb.n_valid), k)
    last_ckpt = info["loop_start_t"] = time.perf_counter()  # (before it: the batch on the host and the devices)
    try:
        with _SigtermAsInterrupt(ckpt is not None):
            while k < n_chunks:
                t0, c0 = time.perf_counter(), info["compile_s"]
                bs, bsn, rec = pending if pending is not None else stepper(bp, bs, bsn)
                bs, bsn = pl.devices.fix(bs), pl.devices.fix(bsn)
                keep_rec = rec is not None and (k + 1) * chunk_steps + int(start_step[0]) > recorder.from_step
                if keep_rec and recorder.cases is not None:  # the gather launched before the chunk queued ahead
                    rec = _take_cases(rec, rec_cases)  # (after it, fetching it would wait for that chunk)
                pending = stepper(bp, bs, bsn) if ahead and k + 1 < n_chunks else None
                info["queued_ahead"] += pending is not None
                t_call = time.perf_counter()
                ended, step_now = _ended(hb.p, hb.cur_idx, bs)  # waits for the chunk
                t_wait = time.perf_counter()
                n_now = int(np.shape(bs.step)[0])
                k += 1
                done = (bs, bsn, (hb.cur_idx, hb.n_valid), k)
                _note_chunk(info, time.perf_counter() - t0 - (info["compile_s"] - c0), n_now, chunk_steps)
                if kept is not None:  # the device's arrays as they are (no copy, no wait: fetched once, at the end)
                    kept.append(bs)
                if keep_rec:
                    records.append(jax.device_get(rec))
                n_active = int(np.sum(~ended[:hb.n_valid]))
                run = ~ended[:hb.n_valid] & (hb.cur_idx[:hb.n_valid] < B)  # running real cases (not padding)
                info["active_per_chunk"].append(int(run.sum()))
                if progress is not None:
                    progress(_progress_info(B, hb, ended, run, step_now, start_step, need, w, k, n_chunks, n_now))
                if interrupt_after_chunks is not None and k - k0 >= interrupt_after_chunks and k < n_chunks:
                    raise KeyboardInterrupt
                t_host = time.perf_counter()
                if stop_when_done and n_active == 0:
                    info["chunk_phases"].append(_phases(t0, t_call, t_wait, t_host, t_host))
                    info["dropped"] = int(pending is not None)  # queued behind the last, every case ended
                    break
                target = min(sz for sz in pl.sizes if sz >= max(n_active, 1))
                if compact and fused and k < n_chunks and _scattered(ended, n_active):
                    if pending is not None:  # the chunk queued behind this one, reordered behind it
                        ps, psn, prec = pending
                        bp, ps, psn = hb.reorder(ended, bp, pl.devices.fix(ps), pl.devices.fix(psn))
                        pending = (ps, psn, prec)
                    else:
                        bp, bs, bsn = hb.reorder(ended, bp, bs, bsn)
                        done = (bs, bsn, (hb.cur_idx, hb.n_valid), k)
                    info["compactions"] += 1
                elif compact and not fused and n_active <= n_now // 2 and target < n_now:
                    hb.scatter_back(bs, bsn)
                    hb.compact(ended, target)
                    bp, bs, bsn = hb.upload()
                    done = (bs, bsn, (hb.cur_idx, hb.n_valid), k)
                    info["compactions"] += 1
                if ckpt is not None and time.perf_counter() - last_ckpt >= checkpoint_s and k < n_chunks:
                    hb.scatter_back(done[0], done[1], done[2])
                    hb.save(ckpt, fingerprint, k, done[2])
                    last_ckpt = time.perf_counter()
                info["chunk_phases"].append(_phases(t0, t_call, t_wait, t_host, time.perf_counter()))
    except KeyboardInterrupt:
        if ckpt is None:
            raise
        # The chunks in flight when the interrupt came are lost; the last finished one is saved, in its order.
        d_s, d_sn, order, d_k = done
        hb.scatter_back(d_s, d_sn, order)
        hb.save(ckpt, fingerprint, d_k, order)
        raise ckpt_mod.interrupt_error(ckpt, d_k, n_chunks) from None
    finally:
        if own_programs:  # a compile still running is of a bucket not reached: let it finish unwaited
            programs.close(wait=False)
    info["loop_end_t"] = time.perf_counter()  # (after it: the batch back on the host, the records joined)
    d_s, d_sn, order, _ = done
    hb.scatter_back(d_s, d_sn, order)
    if ckpt is not None:  # the finished batch too: whatever fails after the rollout, --resume re-simulates nothing
        hb.save(ckpt, fingerprint, n_chunks, order)
    info["wall_s"] = time.perf_counter() - t_wall
    info["compile_work_s"] = programs.compile_s  # every program's own compile (overlapped or not)
    info["precompile_misses"] = programs.misses - misses0
    info["steps_decided"] = int(need[:B].sum())
    if kept is not None:
        kept = ChunkStates(kept, B)
    return _finish(hb, B, snapshot, recorder, records, info, kept)


def peak_device_bytes():
    """Peak memory in use on the first device so far in this process (bytes; None where the backend
    keeps no statistics, e.g. CPU)."""
    try:
        return (jax.local_devices()[0].memory_stats() or {}).get("peak_bytes_in_use")
    except Exception:  # pragma: no cover - a backend without memory statistics
        return None


def batch(trees: list) -> Any:
    """Stack single-case pytrees into one batch (host numpy)."""
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


@functools.partial(jax.jit, static_argnums=0)
def _init_states(w: walker.Walker, p: WalkerParams) -> State:
    return jax.vmap(lambda q: walker.init_state(w, q))(p)


def init_batch(w: walker.Walker, p: WalkerParams, store_root: "str | Path | None" = "default") -> State:
    """Initial states of a batch of cases (vmapped ``walker.init_state``; one program per walker and batch
    shape). Where the program store is on (``engine.program_store``; ``store_root``: its folder, "default":
    under the compile cache, None: none), the program is kept there like a chunk's, so a later run neither
    traces nor lowers it (tracing the walker's kinematics for it took about 0.5 s of every sweep's start)."""
    root = _store_root(store_root)
    if root is None:
        return jax.device_get(_init_states(w, p))
    return jax.device_get(_stored_init(w, _init_signature(p), root)(p))


def init_shapes(w: walker.Walker, p: WalkerParams, store_root: "str | Path | None" = "default") -> State:
    """The shapes and dtypes of :func:`init_batch`'s states (``jax.ShapeDtypeStruct`` leaves), before they are
    computed: the initial states' program lowered (or read back from the program store), neither compiled nor
    run. A sweep starts compiling its chunk programs from these, before it computes the states."""
    root = _store_root(store_root)
    lowered = _stored_init_lowered(w, _init_signature(p), root) if root is not None else None
    if lowered is None:
        return jax.eval_shape(lambda q: _init_states(w, q), p)
    return jax.tree_util.tree_map(lambda o: jax.ShapeDtypeStruct(o.shape, o.dtype), lowered.out_info)


def _store_root(store_root) -> str | None:
    from mjx_walker.engine import program_store

    root = program_store.default_root() if store_root == "default" else store_root
    return None if root is None or jax.process_count() > 1 else str(root)


def _init_signature(p: WalkerParams) -> tuple:
    from mjx_walker.engine.programs import _signature

    return _signature((p,))


@functools.lru_cache(maxsize=64)
def _stored_init_lowered(w: walker.Walker, signature: tuple, root: str):
    """The initial-states program of ``w`` for batches of this signature, lowered through the program store under
    ``root`` (read once per process; a calibration's generations reuse it); None where it cannot be kept there."""
    from mjx_walker.engine import program_store
    from mjx_walker.model.state import structure

    from mjx_walker.engine.programs import _LOWERING

    store = program_store.Store(root)
    key = store.key(w, ("init", None, (), 1), signature)
    leaves = [jax.ShapeDtypeStruct(shape, dtype) for shape, dtype, _, _ in signature[1]]
    (p_abstract,) = jax.tree_util.tree_unflatten(signature[0], leaves)
    try:
        with _LOWERING:  # (one lowering at a time in the process: see programs._LOWERING)
            return store.lower(lambda q: _init_states(w, q), (p_abstract,), structure(), key)
    except Exception as e:  # e.g. an export jax refuses here: traced as without a store
        _store_refused(root, e)
        return None


@functools.lru_cache(maxsize=64)
def _stored_init(w: walker.Walker, signature: tuple, root: str):
    """The compiled initial-states program of :func:`_stored_init_lowered` (or the traced one, where the store
    cannot keep it)."""
    lowered = _stored_init_lowered(w, signature, root)
    if lowered is not None:
        try:
            return lowered.compile()
        except Exception as e:
            _store_refused(root, e)
    return lambda q: _init_states(w, q)


def _store_refused(root: str, e: Exception) -> None:
    warnings.warn(f"the initial states' program could not be kept in the program store ({root}); traced "
                  f"as usual: {type(e).__name__}: {str(e)[:300]}", RuntimeWarning, stacklevel=4)


