"""Chunk programs kept on disk as exported modules (``jax.export``), so a later run neither traces nor
lowers them.

XLA's persistent compilation cache (``mjx-walker``'s ``$MJX_WALKER_CACHE_DIR``) skips the *compile* of a
program seen before, but its key is the lowered module, so every run still traces and lowers every
program first. For the XLA chunk that is under a second; for the fused kernel (``sim.backend =
"pallas"``) it is about 4-5 s a program: the step's jaxpr interpreted onto lane vectors (``lanes``,
some 20,000 primitive binds) and lowered to Triton, once per batch size the rollout reaches. Here a
program is traced and lowered once, exported (StableHLO, the fused kernel inside it as its Triton
module) and written to ``<cache>/programs/<key>.jaxexport``; a later run with the same key reads it,
wraps it in a small jitted call (milliseconds to lower) and compiles that, which XLA's cache then
serves. The first run compiles the same wrapped module, so the two runs share XLA cache entries.

The key is everything the program depends on: the source of the whole ``mjx_walker`` package (any
change of the code is a new key, so a stored program is never stale), the jax, jaxlib, mujoco and
mujoco-mjx versions (MuJoCo compiles the model the chunk closes over, MJX's code is traced into it),
the device kind and 64-bit mode, the walker's compiled sections (``Walker.key``, the trunk, the
backend), the chunk setup (steps, recorder, snapshot lags, unroll) and each argument's shape, dtype and
placement (sharded batches included). Not stored, so lowered as before: programs of a jax.distributed
job (they span processes) and programs whose recorder is not one of the package's own functions (a
user's function could change without changing the key).
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

import jax

from mjx_walker.config.outputs import atomic_write

SUFFIX = ".jaxexport"
COUNTS = ("loaded", "saved", "failed")
"""What :meth:`Store.counts` reports (a sweep's results record each as ``programs_<name>``)."""
_TRITON = "__gpu$xla.gpu.triton"  # the fused kernel's custom call: ours, compiled on this machine's jaxlib


@functools.lru_cache(maxsize=1)
def source_hash() -> str:
    """sha256 of every Python file of the installed ``mjx_walker`` package (paths and contents)."""
    import mjx_walker

    root = Path(mjx_walker.__file__).parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def default_root() -> Path | None:
    """``<compilation cache>/programs`` where JAX's persistent compilation cache is on (the CLI turns it on,
    ``cli._compile_cache``); None (no store) where it is off or ``$MJX_WALKER_PROGRAM_STORE`` is ``0``."""
    d = jax.config.jax_compilation_cache_dir
    if os.environ.get("MJX_WALKER_PROGRAM_STORE", "") == "0" or (d and "://" in d):  # off, or a remote cache
        return None
    try:
        import flatbuffers  # noqa: F401  (jax.export's serialization needs it)
    except ImportError:  # pragma: no cover - a dependency of the package; without it, lower as before
        return None
    return Path(d) / "programs" if d else None


def storable_recorder(recorder) -> bool:
    """Whether a recorder's sample function is named by its module and name alone: one of the package's
    own module-level functions (no closure), so its code is in :func:`source_hash`."""
    if recorder is None:
        return True
    fn = recorder.fn
    return (str(getattr(fn, "__module__", "")).startswith("mjx_walker") and getattr(fn, "__closure__", 1) is None
            and "<" not in getattr(fn, "__qualname__", "<"))


def _recorder_id(recorder) -> tuple | None:
    if recorder is None:
        return None
    return recorder.every, recorder.fn.__module__, recorder.fn.__qualname__


@functools.lru_cache(maxsize=1)
def _versions() -> tuple:
    import importlib.metadata

    import jaxlib
    import mujoco

    try:
        mjx = importlib.metadata.version("mujoco-mjx")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - installed some other way
        mjx = ""
    return jax.__version__, jaxlib.__version__, mujoco.__version__, mjx


class Store:
    """Exported chunk programs under ``root`` (see the module doc). ``loaded`` / ``saved``: how many
    programs this store read and wrote; ``failed``: why programs could not be stored (they were lowered
    as without a store)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.loaded = 0
        self.saved = 0
        self.failed: list[str] = []

    def counts(self) -> dict:
        """Programs read, written and not storable so far (:data:`COUNTS`)."""
        return {"loaded": self.loaded, "saved": self.saved, "failed": len(self.failed)}

    def key(self, w, setup: tuple, signature: tuple, constants: str = "") -> str:
        """The program's file name: everything its text depends on (``constants``: the digest of the fused
        kernel's constant parameters, ``programs.walker_constants``)."""
        chunk_steps, recorder, lags, unroll = setup
        from mjx_walker.engine.kernel import gpu_units

        dev = jax.devices()[0]
        # (the multiprocessors: the fused kernel's block depends on them, kernel.default_block)
        parts = (source_hash(), _versions(), dev.platform, getattr(dev, "device_kind", ""), gpu_units(),
                 bool(jax.config.jax_enable_x64), repr(w.key), w.fixed_trunk, w.backend, chunk_steps,
                 _recorder_id(recorder), tuple(lags), unroll, repr(signature))
        if constants:  # (no constants: the key of before, so stored programs stay valid)
            parts = parts + (constants,)
        return hashlib.sha256(repr(parts).encode()).hexdigest()[:40]

    def lower(self, fn, args, out_tree, key: str):
        """``jax.jit(...).lower`` of ``fn(*args)`` through the stored export of key ``key`` (made and
        written now if there is none). ``out_tree``: the pytree structure of ``fn``'s result (a stored
        program returns flat leaves). Returns the lowered wrapper, whose compiled program takes and
        returns the same pytrees as ``fn``."""
        from jax import export

        leaves, in_tree = jax.tree_util.tree_flatten(args)
        path = self.root / (key + SUFFIX)
        ex = None
        if path.is_file():
            try:
                ex = export.deserialize(bytearray(path.read_bytes()))
                self.loaded += 1
            except Exception:  # a truncated or foreign file: make it again
                ex = None
        if ex is None:
            seen = []

            def flat(*xs):
                out = fn(*jax.tree_util.tree_unflatten(in_tree, xs))
                o, tree = jax.tree_util.tree_flatten(out)
                seen.append(tree)
                return o

            ex = export.export(jax.jit(flat), disabled_checks=[export.DisabledSafetyCheck.custom_call(_TRITON)])(
                *leaves)
            if seen[0] != out_tree:
                raise AssertionError(f"stored program's result structure {seen[0]} is not {out_tree}")
            data = ex.serialize()
            atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))  # whole or absent, also with two runs writing
            self.saved += 1

        def call(*a):
            return jax.tree_util.tree_unflatten(out_tree, ex.call(*jax.tree_util.tree_leaves(a)))

        call.__name__ = call.__qualname__ = "stored_chunk"
        try:
            return jax.jit(call).lower(*args)
        except Exception:
            path.unlink(missing_ok=True)  # a program that cannot be called is not kept for the next run
            raise
