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
  most log2(B) shapes are compiled) so ended cases cost nothing further;
- hand small batches to the host (``host_below=N``): a batch of at most N cases (from the start, or
  once compaction brings it there) is stepped on the host's CPU devices instead of the accelerator. A GPU
  steps a small batch at its launch-bound floor (about 0.2 ms per step whatever the batch), a CPU core
  steps one case in about 0.06 ms; the precision stays the process's (float32 where the accelerator is);
- checkpoint: save the whole batch to a file every ``checkpoint_s`` of wall time and on Ctrl-C /
  SIGTERM; ``rollout(..., checkpoint=path, resume=True)`` continues from it and ends with the same arrays as an
  uninterrupted run (same chunks, same batch shapes, same lanes);
- report progress (:mod:`mjx_walker.progress`).

The case axis is sharded over all local devices with ``jax.sharding`` (one device: no sharding);
batches are padded to a multiple of the device count. On CPU, a program that still calls LAPACK
(``sim.jacobian = "dense"``) is run in blocks of at most :data:`CPU_SAFE_BLOCK` cases: jaxlib 0.10's
batched LAPACK kernels block the XLA intra-op thread pool they run on and deadlock large batches
(README, "CPU hang").
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
import time
import types
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import walker
from .outputs import atomic_write
from .state import State, WalkerParams, done
from .step import step as step_fn

CPU_SAFE_BLOCK = 256
"""Cases per call on CPU when the program contains LAPACK custom calls (measured safe; 1024 hangs)."""
MIN_BUCKET = {"cpu": 64, "gpu": 1024}
"""Compaction never shrinks a batch below this many cases: below it a step costs the same wall time
(a GPU step is launch-bound under ~1000 cases: 5.6 M steps/s at 1,024 cases vs 6.7 k at 1 on an H200),
so a smaller batch would only cost another compile."""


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


def make_chunk(w: walker.Walker, chunk_steps: int, recorder: Recorder | None = None, lags: tuple[int, ...] = (),
               unroll: int = 1):
    """``(p, s, snap) -> (s, snap, records)`` for a batch: ``chunk_steps`` steps of every case.

    Records have shape (batch, chunk_steps / every, ...). ``snap`` is a tuple of states, the k-th updated
    ``lags[k]`` steps after every right heel contact (lag 0: just after it); with no lags it is passed
    through (may be None).
    """
    if recorder is not None and chunk_steps % recorder.every:
        raise ValueError(f"chunk of {chunk_steps} steps is not a multiple of the record interval {recorder.every}")

    def one(p, s, snap):
        s = step_fn(w, p, s)
        if lags:
            since = s.step - 1 - s.last_hc[0]  # steps since the latest right heel contact
            snap = tuple(jax.tree_util.tree_map(lambda a, b: jnp.where(since == lag, a, b), s, sn)
                         for lag, sn in zip(lags, snap))
        return s, snap

    vone = jax.vmap(one)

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


@dataclasses.dataclass
class RolloutResult:
    """Host (numpy) results of :func:`rollout`, in the input's case order.

    Attributes:
      state: final :class:`State` (case axis first); snapshot: state at each case's latest right heel
        contact (or None); records: dict of arrays (case, sample, ...) or None; info: timings and counts
        (``compile_s``, ``run_s``, ``wall_s``, ``chunks``, ``steps_computed`` (case-steps the device
        stepped, padding and frozen cases included), ``steps_decided`` (case-steps the cases needed),
        ``batch_sizes``, ``devices``, ``blocks``, ``resumed_at_chunk``).
    """

    state: Any
    snapshot: Any
    records: dict | None
    info: dict


def _leading(x) -> bool:
    return hasattr(x, "shape") and len(x.shape) >= 1


def _take(tree, idx):
    return jax.tree_util.tree_map(lambda x: x[idx], tree)


def _pad_to(n: int, multiple: int) -> int:
    return int(math.ceil(n / multiple) * multiple)


def _bucket_sizes(B: int, n_dev: int, min_bucket: int) -> list[int]:
    sizes = [B]
    while sizes[-1] // 2 >= max(min_bucket, 1):
        sizes.append(_pad_to(sizes[-1] // 2, n_dev))
    return sorted(set(sizes), reverse=True)


class _Devices:
    """Placement of case-axis arrays over the local devices (no-op for one device)."""

    def __init__(self, devices=None):
        self.devices = list(devices) if devices is not None else jax.local_devices()
        self.n = len(self.devices)
        self.cpu = self.devices[0].platform == "cpu"
        self.mesh = Mesh(np.array(self.devices), ("cases",)) if self.n > 1 else None

    def put(self, tree):
        if self.mesh is None:
            return jax.device_put(tree, self.devices[0])
        sh = NamedSharding(self.mesh, PartitionSpec("cases"))
        rep = NamedSharding(self.mesh, PartitionSpec())
        def one(x):
            if getattr(x, "size", 1) == 0:  # an empty array keeps a replicated layout through jax ops
                x = np.zeros(np.shape(x), np.asarray(x).dtype) if not isinstance(x, np.ndarray) else x
            return jax.device_put(x, sh if _leading(x) else rep)
        return jax.tree_util.tree_map(one, tree)

    def fix(self, tree):
        """Re-place the (empty) leaves a compiled chunk returned replicated, so the next call matches."""
        if self.mesh is None or tree is None:
            return tree
        return jax.tree_util.tree_map(lambda x: self.put(x) if getattr(x, "size", 1) == 0 else x, tree)


def _ended(host_p: WalkerParams, cur_idx: np.ndarray, bs: State) -> tuple[np.ndarray, np.ndarray]:
    """``(ended, step)`` of the current bucket, on the host: :func:`~mjx_walker.state.done` from its
    three fields fetched and the stop steps already there (on the device, as eager ops, each new bucket
    shape compiled three small programs first: about 0.13 s per bucket), and the step fetched with them."""
    o, st, acc = (np.asarray(x) for x in jax.device_get((bs.outcome, bs.step, bs.accepted)))
    ended = done(types.SimpleNamespace(stop_step=np.asarray(host_p.stop_step)[cur_idx]),
                 types.SimpleNamespace(outcome=o, step=st, accepted=acc))
    return np.asarray(ended), st


def _has_lapack(lowered) -> bool:
    try:
        text = lowered.as_text()
    except Exception:  # pragma: no cover - a lowering without text: assume the worst
        return True
    return "lapack" in text


def _signature(args) -> tuple:
    """What a compiled program is specific to: the tree, and each leaf's shape, dtype and placement
    (platform and devices in mesh order, partition spec)."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    def place(sh):
        if sh is None:
            return None
        devs = list(sh.mesh.devices.flat) if hasattr(sh, "mesh") else sorted(sh.device_set, key=lambda d: d.id)
        return tuple((d.platform, d.id) for d in devs), str(getattr(sh, "spec", ""))
    return tree, tuple((tuple(np.shape(x)), str(x.dtype), bool(getattr(x, "weak_type", False)),
                        place(getattr(x, "sharding", None))) for x in leaves)


def _cases(args) -> int:
    """The batch size of a chunk program's arguments ``(p, s, snapshot)`` (s.step is (cases,))."""
    return int(np.shape(args[1].step)[0])


_LOWERING = threading.Lock()
"""Held while a program is lowered (traced to its module). Lowerings that run at once in several threads
can number a program's private functions differently from run to run, and so miss the persistent
compile cache on a warm start; with programs lowered on a background thread (:meth:`Programs.ahead`)
and on demand on the calling thread, this keeps them one at a time."""


class Programs:
    """The compiled chunk programs of one rollout setup (walker and ``make_chunk``'s arguments), one per
    input signature (batch size, device placement). A program is compiled on first use, or ahead of
    it (:meth:`ahead`): lowered one after another, in order (so each program's text, and with it its
    persistent-cache key, is the same in every run), on the calling thread or (``background=True``) on
    one lowering thread, then compiled in background threads. XLA compiles with the GIL released, so
    programs compiled ahead compile side by side and beside the device's work (the steady states, the
    first bucket's chunks); lowering in the background also frees the caller at once (tracing is
    Python, the steady states' host loop mostly waits on the device).

    ``compile_s``: the sum of every program's own compile latency (programs compiled side by side each
    count their own wall time, so this is more than the CPU time when they contend); ``caller_s``: the
    time :meth:`ahead` kept its caller lowering (not in the background); ``misses``: programs compiled
    on demand although programs were compiled ahead (a signature not foreseen); ``events``: one
    ``(what, cases, start, end, thread)`` per lowering and compile (``time.perf_counter`` seconds), for
    a sweep's timeline.
    """

    def __init__(self, w: walker.Walker, chunk_steps: int, recorder: Recorder | None = None,
                 lags: tuple[int, ...] = (), unroll: int = 1):
        self.w = w
        self.setup = (chunk_steps, recorder, tuple(lags), unroll)
        self.jitted = jax.jit(make_chunk(w, chunk_steps, recorder, tuple(lags), unroll))
        self._futures: dict[tuple, Any] = {}
        self._pool = None
        self._lowerer = None  # the one thread that lowers programs compiled ahead in the background
        self._lock = threading.Lock()
        self.compile_s = 0.0
        self.caller_s = 0.0
        self.events: list[tuple] = []
        self._ahead = False  # some program was compiled ahead (from then on, one compiled on demand is a miss)
        self.misses = 0

    def _note(self, what: str, n: int, t0: float) -> None:
        t1 = time.perf_counter()
        with self._lock:
            self.compile_s += t1 - t0
            self.events.append((what, n, t0, t1, threading.current_thread().name))

    def _lower(self, args):
        t0 = time.perf_counter()
        with _LOWERING:  # one lowering at a time in the process, whichever thread asks
            lowered = self.jitted.lower(*args)
        self._note("lower", _cases(args), t0)
        return lowered

    def _compile(self, lowered, n: int):
        t0 = time.perf_counter()
        fn = lowered.compile()
        self._note("compile", n, t0)
        return fn, lowered

    def ahead(self, args_list, background: bool = False) -> None:
        """Start compiling a program for each argument tuple (arrays or ``jax.ShapeDtypeStruct``);
        ``background``: lower them on the lowering thread too, and return at once."""
        import concurrent.futures
        todo = [(k, a) for k, a in ((_signature(a), a) for a in args_list) if k not in self._futures]
        if not todo:
            return
        if self._pool is None:
            self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=max(1, len(todo)),
                                                               thread_name_prefix="mjx-walker-compile")
        if background and self._lowerer is None:
            self._lowerer = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="mjx-walker-lower")
        for k, a in todo:
            if background:  # one lowering thread keeps the order; each compile waits for its own lowering
                lowering = self._lowerer.submit(self._lower, a)
                self._futures[k] = self._pool.submit(lambda lo=lowering, n=_cases(a): self._compile(lo.result(), n))
            else:
                t0 = time.perf_counter()
                lowered = self._lower(a)
                self.caller_s += time.perf_counter() - t0
                self._futures[k] = self._pool.submit(self._compile, lowered, _cases(a))
        self._ahead = True

    def get(self, args, foreseen: bool = True):
        """``(compiled, lowered)`` for these arguments, waiting for (or doing) its compile; a program not
        compiled ahead counts as a miss unless ``foreseen`` is False (the LAPACK-safe CPU blocks)."""
        import concurrent.futures
        k = _signature(args)
        fut = self._futures.get(k)
        if fut is not None and fut.cancelled():  # dropped by close() before it started: compile it now
            fut = None
        if fut is None:
            self.misses += self._ahead and foreseen
            fut = concurrent.futures.Future()
            fut.set_result(self._compile(self._lower(args), _cases(args)))
            self._futures[k] = fut
        return fut.result()

    def close(self, wait: bool = True) -> None:
        """Drop the lowerings and compiles not yet started (a later :meth:`get` of one compiles it on
        demand); ``wait``: also wait for the running ones (False: let them finish in the background, e.g.
        after an interrupt, so nothing waits on a compile whose result is unused)."""
        for name in ("_lowerer", "_pool"):  # lowerings first: a compile waits for its lowering
            pool = getattr(self, name)
            if pool is not None:
                pool.shutdown(wait=wait, cancel_futures=True)
                setattr(self, name, None)

    def __enter__(self) -> "Programs":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(wait=exc_type is None)


def abstract(tree, n: int, devices: "_Devices"):
    """``jax.ShapeDtypeStruct`` leaves of a case-axis tree resized to ``n`` cases and placed as
    ``devices.put`` places them (the arguments to compile a bucket of ``n`` cases ahead)."""
    if tree is None:
        return None
    if devices.mesh is None:
        from jax.sharding import SingleDeviceSharding
        sh = rep = SingleDeviceSharding(devices.devices[0])
    else:
        sh = NamedSharding(devices.mesh, PartitionSpec("cases"))
        rep = NamedSharding(devices.mesh, PartitionSpec())
    def one(x):
        lead = _leading(x)
        shape = (n,) + tuple(np.shape(x))[1:] if lead else tuple(np.shape(x))
        dtype = jax.dtypes.canonicalize_dtype(x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype)
        return jax.ShapeDtypeStruct(shape, dtype, sharding=sh if lead else rep)
    return jax.tree_util.tree_map(one, tree)


@dataclasses.dataclass(frozen=True)
class _Plan:
    """Where a rollout's batches run and which sizes it compiles: ``main`` devices, ``host`` devices (or
    None) for batches of at most ``host_cap`` cases, the padded batch ``Bp`` and the bucket ``sizes``
    (they follow from the whole batch alone, so a resumed run compiles the same shapes)."""

    main: _Devices
    host: _Devices | None
    host_cap: int
    Bp: int
    sizes: list

    def devices_for(self, n: int) -> _Devices:
        return self.host if (self.host is not None and n <= self.host_cap) else self.main


def _plan(B: int, devices, host_below: int, host_devices, min_bucket: int | None) -> _Plan:
    main = _Devices(devices)
    host = None
    if host_below:
        hd = list(host_devices) if host_devices is not None else jax.devices("cpu")
        if hd != main.devices:
            if host_devices is None:  # a CPU device per 64 host cases at least: a few cases gain nothing
                # from more devices (one core each), and 4 cases padded over 16 forced devices run slower
                hd = hd[:max(1, min(len(hd), host_below // MIN_BUCKET["cpu"]))]
            host = _Devices(hd)
    host_cap = _pad_to(host_below, host.n) if host is not None else 0
    top = host if (host is not None and B <= host_cap) else main
    Bp = _pad_to(B, top.n)

    def sizes_of(d: _Devices, n: int) -> list[int]:
        return _bucket_sizes(n, d.n, min_bucket or MIN_BUCKET["cpu" if d.cpu else "gpu"])
    sizes = sizes_of(top, Bp)
    if host is not None and top is main:  # below host_cap the buckets are the host's
        sizes = [sz for sz in sizes if sz > host_cap] + sizes_of(host, host_cap)
    return _Plan(main, host, host_cap, Bp, sizes)


def _ahead_args(p, s, snap, sizes, devices_for, max_block) -> list[tuple]:
    """Abstract chunk arguments of the program each batch size runs, largest first (with ``max_block``:
    a size above it runs in blocks of that size; a CPU size above :data:`CPU_SAFE_BLOCK` is compiled
    whole either way, to learn whether LAPACK is in it)."""
    out, seen = [], set()
    for sz in sorted(sizes, reverse=True):
        d = devices_for(sz)
        n = sz if (max_block is None or sz <= max_block) else _pad_to(max_block, d.n)
        if (n, id(d)) not in seen:
            seen.add((n, id(d)))
            out.append(tuple(abstract(t, n, d) for t in (p, s, snap)))
    return out


def compile_ahead(programs: Programs, p, s, snapshot=None, *, compact: bool = False, devices=None,
                  min_bucket: int | None = None, host_below: int = 0, host_devices=None,
                  max_block: int | None = None, background: bool = False) -> None:
    """Start compiling, in ``programs``' threads, every program a later ``rollout(w, p, s, ...,
    programs=programs)`` with these arguments will need (``p``, ``s``: the batch, or arrays of its
    shapes and dtypes; ``snapshot``: the rollout's ``snapshot`` argument; ``background``: lower them in
    a thread too, see :meth:`Programs.ahead`)."""
    plan = _plan(int(np.shape(s.step)[0]), devices, host_below, host_devices, min_bucket)
    snap = tuple(s for _ in snapshot_lags(snapshot)) or None
    programs.ahead(_ahead_args(p, s, snap, plan.sizes if compact else [plan.Bp], plan.devices_for, max_block),
                   background=background)


def rollout(w: walker.Walker, p: WalkerParams, s: State, steps: int, *, chunk_steps: int | None = None,
            recorder: Recorder | None = None, snapshot=False, compact: bool = False,
            progress=None, checkpoint: str | Path | None = None, checkpoint_s: float = 30.0,
            resume: bool = False, fingerprint: str = "", max_block: int | None = None, devices=None,
            stop_when_done: bool = True, interrupt_after_chunks: int | None = None,
            min_bucket: int | None = None, unroll: int = 1, host_below: int = 0,
            host_devices=None, precompile: bool = False, programs: Programs | None = None) -> RolloutResult:
    """Advance a batch of cases by up to ``steps`` steps (see module docstring).

    Args:
      w: the compiled walker every case shares; p, s: batched parameters and states (case axis first).
      steps: steps to run at most (rounded up to whole chunks; cases stop at their own ``stop_step``).
      chunk_steps: steps per jitted call (None: about 1 s of simulated time, dividing ``steps`` into whole
        chunks of whole record intervals; see :func:`chunking`).
      recorder: what to sample (None: nothing); snapshot: keep the latest right-heel-contact state
        (True), or a tuple of states, the latest ``lag`` steps after one, per lag (a tuple of ints).
      compact: shrink the batch to the cases still running between chunks (not with a recorder).
      progress: ``callable(info_dict)`` after every chunk (see :class:`mjx_walker.progress.Bar`).
      checkpoint: file to save the batch to (and to resume from with ``resume``); ``fingerprint``
        must match on resume (it names the inputs that produced the saved batch).
      max_block: at most this many cases per call (None: all; on CPU with LAPACK calls: 256).
      devices: devices to shard the case axis over (default: all local devices).
      min_bucket: compaction never shrinks the batch below this many cases (None or 0: :data:`MIN_BUCKET`).
      unroll: steps per iteration of the device loop (``lax.fori_loop(unroll=...)``).
      host_below: a batch of at most this many cases runs on ``host_devices`` (0: never; see module
        docstring); host_devices: default the CPU devices (no-op when they are ``devices``).
      precompile: compile the program of every batch size the rollout can reach (with ``compact``, every
        bucket) at the start, side by side in threads, so the smaller buckets compile while the first
        runs (``info["compile_s"]`` is then the wall time spent waiting for compiles,
        ``info["compile_work_s"]`` the compiles' own sum).
      programs: a :class:`Programs` of this rollout's setup, possibly compiling ahead already (e.g.
        started before the steady states were run); None: a fresh one.
      interrupt_after_chunks: for tests, raise KeyboardInterrupt after this many chunks.
    Returns:
      :class:`RolloutResult`.
    """
    if recorder is not None and (compact or checkpoint is not None):
        raise ValueError("recorded rollouts are neither compacted nor checkpointed")
    t_wall = time.perf_counter()
    if chunk_steps is None:
        chunk_steps, _ = chunking(steps, int(round(1.0 / w.dt)), recorder.every if recorder else 1)
    B = int(np.shape(s.step)[0])
    plan = _plan(B, devices, host_below, host_devices, min_bucket)
    main, host, host_cap, Bp, sizes, devices_for = plan.main, plan.host, plan.host_cap, plan.Bp, plan.sizes, plan.devices_for
    # The whole batch lives on the host; only the current bucket (the cases still running) is on the
    # device. Compaction and checkpoints are numpy gathers and scatters (no device-side recompiles).
    host_p = jax.tree_util.tree_map(np.asarray, jax.device_get(p))
    host_s = jax.tree_util.tree_map(lambda x: np.array(x, copy=True), jax.device_get(s))
    if Bp != B:  # pad with copies of the last case (their results are dropped)
        pad = np.concatenate([np.arange(B), np.full(Bp - B, B - 1)])
        host_p, host_s = _take(host_p, pad), _take(host_s, pad)
    lags = snapshot_lags(snapshot)
    host_snap = tuple(jax.tree_util.tree_map(lambda x: np.array(x, copy=True), host_s) for _ in lags) or None
    n_chunks = int(math.ceil(steps / chunk_steps))
    start_step = np.asarray(host_s.step).astype(np.int64)
    stop_step = np.minimum(np.asarray(host_p.stop_step).astype(np.int64), start_step + n_chunks * chunk_steps)
    need = np.maximum(stop_step - start_step, 0)
    cur_idx = np.arange(Bp)
    n_valid = Bp  # rows of the current bucket that are real cases (the rest: filler copies)
    k0 = 0
    ckpt = Path(checkpoint) if checkpoint is not None else None
    if resume and ckpt is not None and ckpt.is_file():
        saved = _load_checkpoint(ckpt, fingerprint, host_s, host_snap)
        host_s, host_snap = saved["state"], saved["snapshot"]
        cur_idx, k0, n_valid = saved["cur_idx"], saved["chunk"], saved["n_valid"]
    own_programs = programs is None  # closed (its compile threads ended) when this rollout ends
    if own_programs:
        programs = Programs(w, chunk_steps, recorder, lags, unroll)
    elif programs.setup != (chunk_steps, recorder, lags, unroll) or programs.w is not w:
        raise ValueError(f"programs were made for another walker or for (chunk_steps, recorder, lags, unroll) = "
                         f"{programs.setup}, not {(chunk_steps, recorder, lags, unroll)}")
    misses0 = programs.misses
    compiled: dict[tuple, Any] = {}
    info = {"compile_s": 0.0, "run_s": 0.0, "chunks": 0, "steps_computed": 0, "batch_sizes": [],
            "devices": [str(d) for d in main.devices], "blocks": 1, "resumed_at_chunk": k0,
            "transfer_s": 0.0, "host_devices": [str(d) for d in host.devices] if host is not None else [],
            "host_chunks": 0, "chunk_run_s": [], "active_per_chunk": [], "start_t": t_wall, "chunk_end_t": []}
    dev = devices_for(len(cur_idx))

    def get_fn(pb, sb, snb, foreseen=True):
        n = int(np.shape(sb.step)[0])
        key = (n, dev is host)
        if key not in compiled:
            t0 = time.perf_counter()
            fn, lowered = programs.get((pb, sb, snb), foreseen)
            info["compile_s"] += time.perf_counter() - t0
            compiled[key] = (fn, dev.cpu and _has_lapack(lowered))
        return compiled[key]

    def run_chunk(pb, sb, snb):
        n = int(np.shape(sb.step)[0])
        block = max_block
        if block is None and dev.cpu and n > CPU_SAFE_BLOCK:
            # Lower once at full size only to learn whether LAPACK is in the program.
            fn, lapack = get_fn(pb, sb, snb)
            if not lapack:
                return fn(pb, sb, snb)
            block = CPU_SAFE_BLOCK
        if block is None or n <= block:
            return get_fn(pb, sb, snb)[0](pb, sb, snb)
        block = _pad_to(block, dev.n)
        info["blocks"] = max(info["blocks"], int(math.ceil(n / block)))
        outs = []
        for a in range(0, n, block):
            idx = np.arange(a, a + block).clip(max=n - 1)
            bp_, bs_, bsn_ = dev.put(_take(pb, idx)), dev.put(_take(sb, idx)), \
                (dev.put(_take(snb, idx)) if snb is not None else None)
            outs.append(get_fn(bp_, bs_, bsn_, foreseen=False)[0](bp_, bs_, bsn_))
        keep = lambda parts: jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:n], *parts)
        return keep([o[0] for o in outs]), (keep([o[1] for o in outs]) if snb is not None else None), \
            (keep([o[2] for o in outs]) if outs[0][2] is not None else None)

    def upload():
        t0 = time.perf_counter()
        out = (dev.put(_take(host_p, cur_idx)), dev.put(_take(host_s, cur_idx)),
               dev.put(_take(host_snap, cur_idx)) if host_snap is not None else None)
        info["transfer_s"] += time.perf_counter() - t0
        return out

    def scatter_back():
        t0 = time.perf_counter()
        valid = cur_idx[:n_valid]
        for full, part in ((host_s, bs), (host_snap, bsn)):
            if full is None:
                continue
            for f, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(jax.device_get(part))):
                f[valid] = np.asarray(b)[:n_valid]
        info["transfer_s"] += time.perf_counter() - t0

    if precompile:  # every bucket this rollout can reach (the current one first), compiled side by side
        reach = [sz for sz in sizes if sz <= len(cur_idx)] if compact else [len(cur_idx)]
        programs.ahead(_ahead_args(host_p, host_s, host_snap, reach, devices_for, max_block))
    bp, bs, bsn = upload()
    records = []
    last_ckpt = time.perf_counter()
    interrupted = False
    old_handler = None
    if ckpt is not None:  # a kill (SIGTERM) is handled like Ctrl-C: save, then stop
        def _term(signum, frame):
            raise KeyboardInterrupt
        try:
            old_handler = signal.signal(signal.SIGTERM, _term)
        except ValueError:  # not the main thread
            old_handler = None
    k = k0
    try:
        while k < n_chunks:
            t0, c0 = time.perf_counter(), info["compile_s"]
            bs, bsn, rec = run_chunk(bp, bs, bsn)
            bs, bsn = dev.fix(bs), dev.fix(bsn)
            ended, step_now = _ended(host_p, cur_idx, bs)  # waits for the chunk
            dt_chunk = time.perf_counter() - t0 - (info["compile_s"] - c0)  # compile is timed apart
            info["run_s"] += dt_chunk
            info["chunk_run_s"].append(round(dt_chunk, 4))
            info["chunk_end_t"].append(time.perf_counter())  # (perf_counter s: a sweep's timeline)
            k += 1
            info["chunks"] += 1
            info["steps_computed"] += int(np.shape(bs.step)[0]) * chunk_steps
            info["batch_sizes"].append(int(np.shape(bs.step)[0]))
            info["host_chunks"] += int(dev is host)
            if rec is not None and k * chunk_steps + int(start_step[0]) > recorder.from_step:
                if recorder.cases is not None:
                    rec = _take(rec, np.asarray(recorder.cases))
                records.append(jax.device_get(rec))
            n_active = int(np.sum(~ended[:n_valid]))
            valid = cur_idx[:n_valid]
            run = ~ended[:n_valid] & (valid < B)  # running real cases (not the padding copies)
            info["active_per_chunk"].append(int(run.sum()))
            if progress is not None:
                work = need.copy()  # an ended case's work is done
                steps_now = step_now.astype(np.int64)[:n_valid][run]
                work[valid[run]] = np.minimum(steps_now - start_step[valid[run]], need[valid[run]])
                progress({"cases": B, "ended": int(B - run.sum()), "steps_done": int(work[:B].sum()),
                          "steps_total": int(need[:B].sum()), "dt": w.dt, "chunk": k, "chunks": n_chunks,
                          "batch": int(np.shape(bs.step)[0])})
            if interrupt_after_chunks is not None and k - k0 >= interrupt_after_chunks and k < n_chunks:
                raise KeyboardInterrupt
            if stop_when_done and n_active == 0:
                break
            n_now = int(np.shape(bs.step)[0])
            if compact and (n_active <= n_now // 2 or (dev is main and n_active <= host_cap)):
                target = min(sz for sz in sizes if sz >= max(n_active, 1))
                if target < n_now:
                    scatter_back()
                    active = cur_idx[:n_valid][~ended[:n_valid]]
                    filler = cur_idx[:n_valid][ended[:n_valid]][:1]
                    if filler.size == 0:  # nothing ended among the real rows: any row fills (dropped)
                        filler = cur_idx[:1]
                    cur_idx = np.concatenate([active, np.repeat(filler, target - len(active))])
                    n_valid = len(active)
                    dev = devices_for(target)
                    bp, bs, bsn = upload()
            if ckpt is not None and time.perf_counter() - last_ckpt >= checkpoint_s and k < n_chunks:
                scatter_back()
                _save_checkpoint(ckpt, fingerprint, host_s, host_snap, cur_idx, n_valid, k)
                last_ckpt = time.perf_counter()
    except KeyboardInterrupt:
        interrupted = True
        if ckpt is None:
            raise
    finally:
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
        if own_programs:  # a compile still running is of a bucket not reached: let it finish unwaited
            programs.close(wait=False)
    if interrupted:
        # The chunk in flight when the interrupt came is lost; the last finished chunk is in bs.
        scatter_back()
        _save_checkpoint(ckpt, fingerprint, host_s, host_snap, cur_idx, n_valid, k)
        raise _interrupt_error(ckpt, k, n_chunks)
    scatter_back()
    if ckpt is not None:  # the finished batch too: whatever fails after the rollout, --resume re-simulates nothing
        _save_checkpoint(ckpt, fingerprint, host_s, host_snap, cur_idx, n_valid, n_chunks)
    info["wall_s"] = time.perf_counter() - t_wall
    info["compile_work_s"] = programs.compile_s  # every program's own compile (overlapped or not)
    info["precompile_misses"] = programs.misses - misses0
    info["steps_decided"] = int(need[:B].sum())
    state = _take(host_s, np.arange(B))
    snap = _take(host_snap, np.arange(B)) if host_snap is not None else None
    if snap is not None and not isinstance(snapshot, tuple):  # snapshot=True: the one state itself
        snap = snap[0]
    recs = None
    if records:
        n_rec = B if recorder.cases is None else len(recorder.cases)
        recs = {k_: np.concatenate([np.asarray(r[k_]) for r in records], axis=1)[:n_rec] for k_ in records[0]}
    return RolloutResult(state=state, snapshot=snap, records=recs, info=info)


class RolloutInterrupted(KeyboardInterrupt):
    """Raised after an interrupted rollout saved its checkpoint (message: how to resume)."""


def _interrupt_error(path: Path, k: int, n: int) -> RolloutInterrupted:
    return RolloutInterrupted(f"interrupted after chunk {k} of {n}; progress saved to {path} (run again with --resume)")


def _save_checkpoint(path: Path, fingerprint: str, s, snap, cur_idx, n_valid: int, k: int) -> None:
    """Atomically write the batch (host states, snapshots, the current bucket) to ``path``."""
    leaves, _ = jax.tree_util.tree_flatten(s)
    arrays = {f"s{i}": np.asarray(x) for i, x in enumerate(leaves)}
    if snap is not None:
        arrays.update({f"n{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_flatten(snap)[0])})

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, fingerprint=np.asarray(fingerprint), chunk=np.asarray(k), cur_idx=np.asarray(cur_idx),
                     n_valid=np.asarray(n_valid), **arrays)
    atomic_write(path, write)


def _load_checkpoint(path: Path, fingerprint: str, template, snap_template) -> dict:
    from .config import ConfigError

    try:
        z = np.load(path, allow_pickle=False)
        fp = str(z["fingerprint"])
        leaves, treedef = jax.tree_util.tree_flatten(template)
        state = jax.tree_util.tree_unflatten(treedef, [np.array(z[f"s{i}"]) for i in range(len(leaves))])
        snap = None
        if snap_template is not None:
            n_leaves, n_def = jax.tree_util.tree_flatten(snap_template)
            snap = jax.tree_util.tree_unflatten(n_def, [np.array(z[f"n{i}"]) for i in range(len(n_leaves))])
        out = {"state": state, "snapshot": snap, "cur_idx": np.asarray(z["cur_idx"]), "chunk": int(z["chunk"]),
               "n_valid": int(z["n_valid"])}
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigError(f"checkpoint {path} is unreadable ({exc}); delete it to start over") from None
    if fp != fingerprint:
        raise ConfigError(f"checkpoint {path} was written for other inputs (the sweep file, config or code changed); "
                          "delete it or use a new --out")
    for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(template)):
        if np.shape(a) != np.shape(b) or np.asarray(a).dtype != np.asarray(b).dtype:
            raise ConfigError(f"checkpoint {path} does not match this batch (shape or precision); delete it or "
                              "use a new --out")
    return out


def peak_device_bytes():
    """Peak memory in use on the first device so far in this process (bytes; None where the backend
    keeps no statistics, e.g. CPU)."""
    try:
        return (jax.devices()[0].memory_stats() or {}).get("peak_bytes_in_use")
    except Exception:  # pragma: no cover - a backend without memory statistics
        return None


def batch(trees: list) -> Any:
    """Stack single-case pytrees into one batch (host numpy)."""
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def init_batch(w: walker.Walker, p: WalkerParams) -> State:
    """Initial states of a batch of cases (jitted, vmapped ``walker.init_state``)."""
    return jax.device_get(jax.jit(jax.vmap(lambda q: walker.init_state(w, q)))(p))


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
