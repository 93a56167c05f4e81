"""The compiled chunk programs of a rollout, one per input signature, compiled on demand or ahead of
their use (lowered in order on one thread, compiled side by side in threads, beside the device's work)."""

from __future__ import annotations

import threading
import time
import warnings
from typing import Any

import jax
import numpy as np

from mjx_walker.engine import program_store
from mjx_walker.engine.chunk import Recorder, make_chunk, snapshot_lags
from mjx_walker.engine.devices import abstract, pad_to, plan
from mjx_walker.model import walker


def chunk_program(w: walker.Walker, chunk_steps: int, recorder: Recorder | None = None, lags: tuple[int, ...] = (),
                  unroll: int = 1, constants: dict | None = None):
    """The chunk function of the walker's backend (``sim.backend``): ``make_chunk`` (XLA) or the fused
    Pallas kernel (``kernel.make_fused_chunk``, with ``constants``; ``unroll`` does not apply). Same
    signature and results."""
    if w.backend == "pallas":
        from mjx_walker.engine.kernel import make_fused_chunk
        return make_fused_chunk(w, chunk_steps, recorder, tuple(lags), constants=constants)
    return make_chunk(w, chunk_steps, recorder, tuple(lags), unroll)


PER_CASE = ("stop_step", "orbit_", "reset_", "push_", "delay_start", "init_")
"""Parameter leaves (name prefixes) that differ between the cases of a sweep of one walker: pushes, reset
modes, stop steps, early-acceptance references, initial states. The fused kernel keeps them as data."""


def leaf_names(p) -> list[str]:
    """The parameter leaves' names, in leaf order (``f_max``, ``push_force``, ...)."""
    return [jax.tree_util.keystr(k).lstrip(".") for k, _ in jax.tree_util.tree_flatten_with_path(p)[0]]


def walker_leaves(p) -> dict[int, np.ndarray]:
    """The host batch ``p``'s leaves that are not per-case ones (:data:`PER_CASE`) and hold one value in every
    case, with that value: the walker's own parameters."""
    from mjx_walker.engine.kernel import uniform_leaves

    names = leaf_names(p)
    return {i: v for i, v in uniform_leaves(p).items() if not names[i].startswith(PER_CASE)}


def walker_constants(w: walker.Walker, p) -> dict[int, np.ndarray]:
    """What the fused kernel compiles in as constants for the host batch ``p``: every parameter leaf that is
    not a per-case one (:data:`PER_CASE`) and holds the same value in every case (the walker's own
    parameters, in a sweep of one walker or a calibration's unsearched ones); ``{}`` on the XLA backend.

    Why: the kernel carries each parameter in a register through its step loop; the walker's 265 spill,
    and folded on the host (x * 1, x * 0, constant arithmetic) they cost no instruction at all. Per-case
    values stay data, so a sweep's cases never make a kernel each."""
    return walker_leaves(p) if w.backend == "pallas" else {}


def _digest(constants: dict) -> str:
    import hashlib
    h = hashlib.sha256()
    for i in sorted(constants):
        v = np.ascontiguousarray(constants[i])
        h.update(repr((i, str(v.dtype), v.shape)).encode())
        h.update(v.tobytes())
    return h.hexdigest()[:20]


def has_lapack(lowered) -> bool:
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

    ``store``: where programs are kept traced and lowered between runs (:mod:`~mjx_walker.engine.program_store`;
    "default": under JAX's persistent compilation cache where it is on; None: nowhere).

    ``compile_s``: the sum of every program's own compile latency (programs compiled side by side each
    count their own wall time, so this is more than the CPU time when they contend); ``caller_s``: the
    time :meth:`ahead` kept its caller lowering (not in the background); ``misses``: programs compiled
    on demand although programs were compiled ahead (a signature not foreseen); ``events``: one
    ``(what, cases, start, end, thread)`` per lowering and compile (``time.perf_counter`` seconds), for
    a sweep's timeline.
    """

    def __init__(self, w: walker.Walker, chunk_steps: int, recorder: Recorder | None = None,
                 lags: tuple[int, ...] = (), unroll: int = 1, store: "program_store.Store | None | str" = "default"):
        self.w = w
        self.setup = (chunk_steps, recorder, tuple(lags), unroll)
        self.constants: dict | None = None  # the fused kernel's (fix_constants), fixed before the first lowering
        self.chunk = chunk_program(w, chunk_steps, recorder, tuple(lags), unroll)
        self.jitted = jax.jit(self.chunk)
        if store == "default":
            root = program_store.default_root()
            store = program_store.Store(root) if root is not None else None
        self.store = store
        self._futures: dict[tuple, Any] = {}
        self._pool = None
        self._lowerer = None  # the one thread that lowers programs compiled ahead in the background
        self._lock = threading.Lock()
        self.compile_s = 0.0
        self.caller_s = 0.0
        self.events: list[tuple] = []
        self._ahead = False  # some program was compiled ahead (from then on, one compiled on demand is a miss)
        self.misses = 0

    def fix_constants(self, p) -> None:
        """Fix the fused kernel's constants from the host batch ``p`` (:func:`walker_constants`) on first use;
        later, check that ``p`` holds every one of them in every case (a ValueError naming the leaf if not:
        these programs would give that batch another walker's results). Before any program is lowered;
        programs lowered before it keep no constants."""
        if self.constants is None:
            self.constants = walker_constants(self.w, p)
            if self.constants:
                chunk_steps, recorder, lags, unroll = self.setup
                self.chunk = chunk_program(self.w, chunk_steps, recorder, lags, unroll, self.constants)
                self.jitted = jax.jit(self.chunk)
            return
        bad = self._lacking(p)
        if bad is not None:
            raise ValueError(f"parameters.{leaf_names(p)[bad]}: these programs compiled it in as a constant of the "
                             "fused kernel, and this batch holds other values; make new programs for it")

    def fits(self, p) -> bool:
        """Whether these programs compute the host batch ``p`` (it holds their constants, or none are fixed yet)."""
        return self._lacking(p) is None

    def _lacking(self, p) -> int | None:
        """The index of a constant leaf that the host batch ``p`` does not hold in every case, or None (also
        while no constants are fixed)."""
        if not self.constants:
            return None
        from mjx_walker.engine.kernel import holds

        leaves = jax.tree_util.tree_leaves(p)
        return next((i for i, v in self.constants.items() if not holds(leaves[i], v)), None)

    def _note(self, what: str, n: int, t0: float) -> None:
        t1 = time.perf_counter()
        with self._lock:
            self.compile_s += t1 - t0
            self.events.append((what, n, t0, t1, threading.current_thread().name))

    def _out_tree(self, args):
        """The pytree structure of the chunk's result ``(s, snap, records)`` for ``args``, without tracing
        the chunk (the recorder's sample traced on one case)."""
        p, s, snap = args
        recorder = self.setup[1]
        rec = None
        if recorder is not None:
            case = lambda t: jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(np.shape(x)[1:], x.dtype), t)
            rec = jax.eval_shape(lambda q, x: recorder.fn(self.w, q, x), case(p), case(s))
        return jax.tree_util.tree_structure((s, snap, rec))

    def _stored(self, args) -> bool:
        """Whether this program goes through the store: one is set and the batch is in this process
        (a jax.distributed job's programs span processes: lowered as without a store)."""
        if self.store is None or not program_store.storable_recorder(self.setup[1]):
            return False
        return all(d.process_index == jax.process_index() for x in jax.tree_util.tree_leaves(args)
                   if getattr(x, "sharding", None) is not None for d in x.sharding.device_set)

    def _lower(self, args):
        t0 = time.perf_counter()
        if self.constants is None:  # lowered before any batch was seen: no constants, from now on
            self.constants = {}
        with _LOWERING:  # one lowering at a time in the process, whichever thread asks
            lowered = None
            if self._stored(args):
                key = self.store.key(self.w, self.setup, _signature(args), _digest(self.constants))
                try:
                    lowered = self.store.lower(self.chunk, args, self._out_tree(args), key)
                except Exception as e:  # e.g. a custom call jax.export refuses: lower it as without a store
                    self.store.failed.append(f"{type(e).__name__}: {str(e)[:300]}")
                    if len(self.store.failed) == 1:
                        warnings.warn(f"a chunk program could not be kept in the program store ({self.store.root}); "
                                      f"lowered as usual: {self.store.failed[0]}", RuntimeWarning, stacklevel=2)
            if lowered is None:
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


def ahead_args(p, s, snap, sizes, devices, max_block) -> list[tuple]:
    """Abstract chunk arguments of the program each batch size runs, largest first (with ``max_block``:
    a size above it runs in blocks of that size; a CPU size above :data:`CPU_SAFE_BLOCK` is compiled
    whole either way, to learn whether LAPACK is in it)."""
    out, seen = [], set()
    for sz in sorted(sizes, reverse=True):
        d = devices
        n = sz if (max_block is None or sz <= max_block) else pad_to(max_block, d.n)
        if (n, id(d)) not in seen:
            seen.add((n, id(d)))
            out.append(tuple(abstract(t, n, d) for t in (p, s, snap)))
    return out


def in_place(w: walker.Walker) -> bool:
    """Whether a rollout of ``w`` keeps one bucket and compacts it in place (the fused backend: its
    ended blocks stop inside the kernel, ``loop.rollout``), rather than one bucket per size."""
    return w.backend == "pallas"


def compile_ahead(programs: Programs, p, s, snapshot=None, *, compact: bool = False, devices=None,
                  min_bucket: int | None = None, max_block: int | None = None, background: bool = False) -> None:
    """Start compiling, in ``programs``' threads, every program a later ``rollout(w, p, s, ...,
    programs=programs)`` with these arguments will need (``p``, ``s``: the batch, or arrays of its
    shapes and dtypes; ``snapshot``: the rollout's ``snapshot`` argument; ``background``: lower them in
    a thread too, see :meth:`Programs.ahead`)."""
    if not isinstance(jax.tree_util.tree_leaves(p)[0], jax.ShapeDtypeStruct):  # values: the kernel's constants
        programs.fix_constants(jax.device_get(p))
    pl = plan(int(np.shape(s.step)[0]), devices, min_bucket, single=in_place(programs.w))
    snap = tuple(s for _ in snapshot_lags(snapshot)) or None
    programs.ahead(ahead_args(p, s, snap, pl.sizes if compact else [pl.Bp], pl.devices, max_block),
                   background=background)
