"""The fused backend (``sim.backend = "pallas"``): a whole chunk of steps as one Pallas kernel.

``make_chunk`` runs a chunk as a ``fori_loop`` over ``vmap`` of the one-case step: XLA compiles each
step into a few dozen GPU kernels (about 26 for the planar walker), and the batch waits for each
launch, about 100 us a step whatever the batch. Here the same one-case step (``chunk.case_step``,
the equations of ``model``) becomes the body of one kernel:

- the batch is laid out as structure of arrays: every scalar of every state and parameter leaf is a
  row of a (rows, cases) array, floats in one, integers and flags (as int32) in another;
- one program runs a block of ``block`` cases; it loads its state rows into registers, steps
  ``chunk_steps`` times in a loop inside the kernel (``lanes``: the step's jaxpr interpreted on (block,)
  vectors, so every quantity is one register per thread), and writes the rows back once;
- the parameters are re-read from memory where the step uses them (cached; they never change);
- a block whose cases have all ended stops stepping (the step freezes an ended case, so stopping is
  exact); the engine's compaction between chunks drops ended cases as with the XLA backend;
- with a recorder, the recorded pytree is computed in the kernel every ``every`` steps and written to
  a (rows, samples, cases) output.

The chunk has ``make_chunk``'s signature and results, so the engine (rollout, compaction, checkpoints,
snapshots) is the same for both backends. On a CPU the kernel runs in Pallas's interpret mode (tests;
slow to compile); on a GPU through Triton.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl

from mjx_walker.engine import lanes
from mjx_walker.engine.chunk import Recorder, case_step, make_chunk
from mjx_walker.model import walker
from mjx_walker.model.state import done as done_fn

INT = jnp.int32


@dataclasses.dataclass(frozen=True)
class _Leaf:
    """Where a leaf's per-case scalars sit in the packed rows."""

    kind: str  # "f" or "i"
    row: int
    shape: tuple
    dtype: Any

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=int))


def _layout(leaves) -> tuple[list[_Leaf], dict]:
    """Row layout of batched leaves (cases, *shape): floats in 'f', everything else in 'i' (int32)."""
    rows = {"f": 0, "i": 0}
    out = []
    for x in leaves:
        kind = "f" if jnp.issubdtype(x.dtype, jnp.floating) else "i"
        if kind == "i" and np.dtype(x.dtype).itemsize > 4:
            raise ValueError(f"a {x.dtype} leaf: the fused kernel packs integers as int32")
        shape = tuple(x.shape[1:])
        out.append(_Leaf(kind, rows[kind], shape, x.dtype))
        rows[kind] += out[-1].size
    return out, rows


def _padded_rows(n: int) -> int:
    """Rows of a packed array: at least 1, a power of two (Triton's block dimensions are)."""
    return 1 << max(0, math.ceil(math.log2(max(n, 1))))


def _pack(leaves, layout, rows, kind, dtype, blk, nblocks):
    """(nblocks, rows, blk) of the leaves of ``kind``: block j holds cases j*blk.. as lanes, every scalar
    of a leaf a row; the last case repeated into the padding lanes. (A block's strides do not depend on
    the number of blocks, so one compiled kernel serves every batch size of a block size.)"""
    n = leaves[0].shape[0]
    parts = [x.reshape(n, -1).astype(dtype) for x, lf in zip(leaves, layout) if lf.kind == kind and lf.size]
    a = jnp.concatenate(parts, axis=1) if parts else jnp.zeros((n, 0), dtype)
    a = jnp.pad(a, ((0, 0), (0, _padded_rows(rows) - a.shape[1])))
    a = jnp.pad(a, ((0, nblocks * blk - n), (0, 0)), mode="edge")
    return jnp.transpose(a.reshape(nblocks, blk, -1), (0, 2, 1))


def _rows_of(a, n):
    """(rows, n) from a packed (nblocks, rows, blk) array."""
    nb, rows, blk = a.shape
    return jnp.transpose(a, (1, 0, 2)).reshape(rows, nb * blk)[:, :n]


def _unpack(packed: dict, layout, n):
    rows = {k: _rows_of(v, n) for k, v in packed.items()}
    return [rows[lf.kind][lf.row:lf.row + lf.size].T.reshape((n,) + lf.shape).astype(lf.dtype) for lf in layout]


def _load(refs: dict, layout) -> list[np.ndarray]:
    """Lane arrays of the leaves, each element a (block,) vector read from its row."""
    out = []
    for lf in layout:
        a = np.empty(lf.shape, object)
        for k, idx in enumerate(np.ndindex(lf.shape)):
            v = refs[lf.kind][lf.row + k, :]
            a[idx] = v if v.dtype == lf.dtype else v.astype(lf.dtype)
        out.append(a)
    return out


def _flat(arrays, layout, block) -> list:
    """Every element of the lane arrays as a (block,) vector of its leaf's dtype, in layout order."""
    return [lanes.vector(e, block, lf.dtype) for a, lf in zip(arrays, layout) for e in a.reshape(-1)]


def _unflat(flat, layout) -> list[np.ndarray]:
    out, k = [], 0
    for lf in layout:
        a = np.empty(lf.shape, object)
        for idx in np.ndindex(lf.shape):
            a[idx] = flat[k]
            k += 1
        out.append(a)
    return out


def _store(refs: dict, flat, layout, col=None):
    k = 0
    for lf in layout:
        for j in range(lf.size):
            v = flat[k]
            k += 1
            ref = refs[lf.kind]
            target = v.astype(ref.dtype) if v.dtype != ref.dtype else v
            if col is None:
                ref[lf.row + j, :] = target
            else:
                ref[lf.row + j, col, :] = target


def block_size(cases: int, limit: int = 128) -> int:
    """Cases per program: the batch rounded up to a power of two, from 32 (a warp) up to ``limit``."""
    return max(32, min(limit, 1 << max(0, math.ceil(math.log2(max(cases, 1))))))


def make_fused_chunk(w: walker.Walker, chunk_steps: int, recorder: Recorder | None = None,
                     lags: tuple[int, ...] = (), block: int | None = None, interpret: bool | None = None):
    """``(p, s, snap) -> (s, snap, records)``: ``make_chunk``'s chunk as one Pallas kernel (module doc).

    ``block``: cases per program (None: :func:`block_size`); ``interpret``: Pallas interpret mode (None:
    on a CPU)."""
    if w.planar is None:
        raise ValueError("the fused kernel needs sim.dynamics = 'planar' (MJX's own dynamics are not fused)")
    if recorder is not None and chunk_steps % recorder.every:
        raise ValueError(f"chunk of {chunk_steps} steps is not a multiple of the record interval {recorder.every}")
    one = case_step(w, tuple(lags))

    if block is not None and (block < 1 or block & (block - 1)):
        raise ValueError(f"block = {block}: must be a power of two (Triton's block dimensions are)")

    def chunk(p, s, snap):
        n = int(s.step.shape[0])
        if n == 0:  # no case: no kernel (the XLA chunk handles empty arrays)
            return make_chunk(w, chunk_steps, recorder, tuple(lags))(p, s, snap)
        blk = block or block_size(n)
        nblocks = -(-n // blk)
        case = lambda t: jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), t)
        carry_in = (s, snap)
        closed, _ = lanes.trace(one, case(p), *case(carry_in))
        stop_closed, _ = lanes.trace(done_fn, case(p), case(s))
        p_leaves = jax.tree_util.tree_leaves(p)
        c_leaves, c_tree = jax.tree_util.tree_flatten(carry_in)
        fdt = next((x.dtype for x in c_leaves if jnp.issubdtype(x.dtype, jnp.floating)), jnp.float32)
        p_lay, p_rows = _layout(p_leaves)
        c_lay, c_rows = _layout(c_leaves)
        n_s = len(jax.tree_util.tree_leaves(s))
        rec_closed = rec_lay = rec_tree = None
        samples = 0
        if recorder is not None:
            samples = chunk_steps // recorder.every
            rec_closed, rec_tree = lanes.trace(lambda q, x: recorder.fn(w, q, x), case(p), case(s))
            # the recorded leaves' layout, from the traced outputs (a batch of one, as _layout reads)
            rec_lay, rec_rows = _layout([jax.ShapeDtypeStruct((1,) + a.shape, a.dtype) for a in rec_closed.out_avals])

        def kernel(pf, pi, cf, ci, *outs):
            of, oi = outs[0], outs[1]
            prefs = {"f": pf, "i": pi}
            state = _flat(_load({"f": cf, "i": ci}, c_lay), c_lay, blk)

            def advance(flat):
                p_arr = _load(prefs, p_lay)
                new = lanes.run(closed, p_arr + _unflat(flat, c_lay), blk)
                return _flat(new, c_lay, blk)

            def steps(k, flat):
                """Up to k steps; a block whose cases have all ended stops (the step freezes them anyway)."""
                def cond(c):
                    i, f = c
                    s_arr = _unflat(list(f), c_lay)[:n_s]
                    stop = lanes.run(stop_closed, _load(prefs, p_lay) + s_arr, blk)[0][()]
                    # some case of the block still going: min over the lanes (a reduction every backend has)
                    going = jnp.min(lanes.vector(stop, blk, jnp.bool_).astype(jnp.int32)) == 0
                    return (i < k) & going

                return jax.lax.while_loop(cond, lambda c: (c[0] + 1, tuple(advance(list(c[1])))),
                                          (jnp.int32(0), tuple(flat)))[1]

            if recorder is None:
                state = steps(chunk_steps, state)
            else:
                rrefs = {"f": outs[2], "i": outs[3]}

                def sample(j, flat):
                    flat = steps(recorder.every, flat)
                    s_arr = _unflat(list(flat), c_lay)[:n_s]
                    rec = lanes.run(rec_closed, _load(prefs, p_lay) + s_arr, blk)
                    _store(rrefs, _flat(rec, rec_lay, blk), rec_lay, col=j)
                    return tuple(flat)

                state = jax.lax.fori_loop(0, samples, sample, tuple(state))
            _store({"f": of, "i": oi}, list(state), c_lay)

        packed_p = {k: _pack(p_leaves, p_lay, p_rows[k], k, fdt if k == "f" else INT, blk, nblocks) for k in "fi"}
        packed_c = {k: _pack(c_leaves, c_lay, c_rows[k], k, fdt if k == "f" else INT, blk, nblocks) for k in "fi"}
        spec = lambda a: pl.BlockSpec((None, a.shape[1], blk), lambda j: (j, 0, 0))
        out_shape = [jax.ShapeDtypeStruct(packed_c[k].shape, packed_c[k].dtype) for k in "fi"]
        out_specs = [spec(packed_c[k]) for k in "fi"]
        if recorder is not None:
            for k in "fi":
                shape = (nblocks, _padded_rows(rec_rows[k]), _padded_rows(samples), blk)  # power-of-two blocks
                out_shape.append(jax.ShapeDtypeStruct(shape, fdt if k == "f" else INT))
                out_specs.append(pl.BlockSpec((None, shape[1], shape[2], blk), lambda j: (j, 0, 0, 0)))
        gpu = jax.devices()[0].platform == "gpu" if interpret is None else not interpret
        kw = {}
        if gpu:
            from jax.experimental.pallas import triton as pltriton
            kw["compiler_params"] = pltriton.CompilerParams(num_warps=max(1, blk // 32), num_stages=1)
        call = pl.pallas_call(kernel, out_shape=tuple(out_shape), grid=(nblocks,),
                              in_specs=[spec(packed_p["f"]), spec(packed_p["i"]), spec(packed_c["f"]),
                                        spec(packed_c["i"])],
                              out_specs=tuple(out_specs), input_output_aliases={2: 0, 3: 1},
                              interpret=not gpu, **kw)
        res = call(packed_p["f"], packed_p["i"], packed_c["f"], packed_c["i"])
        s_new, snap_new = jax.tree_util.tree_unflatten(c_tree, _unpack({"f": res[0], "i": res[1]}, c_lay, n))
        records = None
        if recorder is not None:
            rec = []
            for lf in rec_lay:
                a = {"f": res[2], "i": res[3]}[lf.kind][:, lf.row:lf.row + lf.size, :samples]  # (nblocks, size, samples, blk)
                a = jnp.transpose(a, (0, 3, 2, 1)).reshape(nblocks * blk, samples, lf.size)[:n]
                a = a.reshape((n, samples) + lf.shape)
                rec.append(a.astype(lf.dtype))
            records = jax.tree_util.tree_unflatten(rec_tree, rec)
        return s_new, snap_new, records

    return chunk
