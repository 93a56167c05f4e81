"""The fused backend (``sim.backend = "pallas"``): a whole chunk of steps as one Pallas kernel.

``make_chunk`` runs a chunk as a ``fori_loop`` over ``vmap`` of the one-case step: XLA compiles each
step into a few dozen GPU kernels (about 26 for the planar walker), and the batch waits for each
launch, about 100 us a step whatever the batch. Here the same one-case step (``chunk.case_step``,
the equations of ``model``) becomes the body of one kernel:

- the batch is laid out as structure of arrays: every scalar of every state and parameter leaf is a
  row of a (rows, cases) array, floats in one, integers and flags (as int32) in another;
- one program runs a block of ``block`` cases; it reads each packed block (parameters and state, floats
  and integers) with one load and splits it into rows in registers, steps ``chunk_steps`` times in a
  loop inside the kernel (``lanes``: the step's jaxpr interpreted on (block,) vectors, so every quantity
  is one register per thread), and writes the state back with one store (a load or store per row made
  Triton's compile take many minutes: :func:`_split_rows`);
- the parameters are read once and carried through the loop (:func:`_opaque` says why it must look
  changed to the compiler);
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


def _pack(leaves, layout, rows, kind, dtype, blk, nblocks, n):
    """(nblocks, rows, blk) of the leaves of ``kind``: block j holds cases j*blk.. as lanes, every scalar
    of a leaf a row; the last case repeated into the padding lanes. (A block's strides do not depend on
    the number of blocks, so one compiled kernel serves every batch size of a block size.)"""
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


def _split_rows(x) -> list:
    """The rows of a (rows, block) value as (block,) vectors (``rows`` a power of two).

    Why whole blocks: one load of the block and a split in registers, not one load per row. Triton's
    coalescing pass walks, for every memory operation, the slice of operations connected to it; with a
    load per row (hundreds) each walk spans the kernel and the compile takes many minutes. The split
    runs once per launch, outside the step loop."""
    rows, blk = x.shape
    if rows == 1:
        return [x.reshape(blk)]
    return [r.reshape(blk) for r in jnp.split(x, rows, axis=0)]


def _join_rows(rows: list):
    """(len(rows), block) from (block,) vectors (a power of two of them): pairs joined along a new last axis,
    level by level (the joins Triton has), then one transpose."""
    n, blk = len(rows), rows[0].shape[0]
    if n == 1:
        return rows[0].reshape(1, blk)
    level = rows
    while len(level) > 1:
        # element i joined with element i + half: the new last axis is the highest bit left of the row index,
        # so at the end (block, 2, ..., 2) holds the row index in binary, most significant first
        half = len(level) // 2
        level = [jnp.stack([level[i], level[i + half]], axis=-1) for i in range(half)]
    return jnp.transpose(level[0].reshape(blk, n), (1, 0))


def _arrays(rows: dict, layout) -> list[np.ndarray]:
    """Lane arrays of the leaves, each element a (block,) vector: its row, as the leaf's dtype."""
    out = []
    for lf in layout:
        a = np.empty(lf.shape, object)
        for k, idx in enumerate(np.ndindex(lf.shape)):
            v = rows[lf.kind][lf.row + k]
            a[idx] = v if v.dtype == lf.dtype else v.astype(lf.dtype)
        out.append(a)
    return out


def _into_rows(rows: dict, flat, layout) -> dict:
    """``rows`` (kind -> list of row vectors) with the rows of the leaves replaced by ``flat`` (the leaves'
    elements in layout order), each cast to its row's dtype; rows no leaf covers (padding) kept."""
    out = {k: list(v) for k, v in rows.items()}
    k = 0
    for lf in layout:
        for j in range(lf.size):
            v, ref_dt = flat[k], out[lf.kind][lf.row + j].dtype
            out[lf.kind][lf.row + j] = v.astype(ref_dt) if v.dtype != ref_dt else v
            k += 1
    return out


def _flat(arrays, layout, block) -> list:
    """Every element of the lane arrays as a (block,) vector of its leaf's dtype, in layout order."""
    return lanes.flatten(arrays, [lf.dtype for lf in layout], block)


def _unflat(flat, layout) -> list[np.ndarray]:
    return lanes.unflatten(flat, [lf.shape for lf in layout])


_MOV = {np.dtype(np.float32): ("mov.f32 $0, $1;", "=f,f"), np.dtype(np.float64): ("mov.f64 $0, $1;", "=d,d"),
        np.dtype(np.int32): ("mov.b32 $0, $1;", "=r,r")}


def _opaque(v):
    """``v``, through a register move the compiler cannot look into (Triton's inline PTX).

    Why: the parameters are read once, before the step loop, and carried through it unchanged. Left
    unchanged, MLIR's canonicalizer forwards such loop arguments to their initial values, and every use
    inside the loop becomes a direct use of the parameter load (connecting the load to the whole step for
    the slice walks above). ptxas removes the move (a copy between registers)."""
    from jax.experimental.pallas import triton as pltriton
    asm, constraints = _MOV[np.dtype(v.dtype)]
    return pltriton.elementwise_inline_asm(asm, args=[v], constraints=constraints, pack=1,
                                           result_shape_dtypes=[jax.ShapeDtypeStruct(v.shape, v.dtype)])[0]


def block_size(cases: int, limit: int = 128) -> int:
    """Cases per program: the batch rounded up to a power of two, from 32 (a warp) up to ``limit``."""
    return max(32, min(limit, 1 << max(0, math.ceil(math.log2(max(cases, 1))))))


def holds(x, value) -> bool:
    """Whether every case of the batched host leaf ``x`` (case axis first) holds ``value`` (NaN equal to NaN)."""
    x = np.asarray(x)
    return np.array_equal(x, np.broadcast_to(value, x.shape), equal_nan=x.dtype.kind == "f")


def uniform_leaves(p) -> dict[int, np.ndarray]:
    """``{leaf index: value}`` of the parameter leaves (host arrays, case axis first) that hold the same value
    in every case: what :func:`make_fused_chunk` can compile in as ``constants``."""
    out = {}
    for i, x in enumerate(jax.tree_util.tree_leaves(p)):
        x = np.asarray(x)
        if x.shape[0] and holds(x, x[:1]):
            out[i] = x[0].copy()
    return out


def make_fused_chunk(w: walker.Walker, chunk_steps: int, recorder: Recorder | None = None,
                     lags: tuple[int, ...] = (), block: int | None = None, interpret: bool | None = None,
                     poly_math: bool = True, constants: dict[int, np.ndarray] | None = None):
    """``(p, s, snap) -> (s, snap, records)``: ``make_chunk``'s chunk as one Pallas kernel (module doc).

    ``block``: cases per program (None: :func:`block_size`); ``interpret``: Pallas interpret mode (None:
    on a CPU); ``poly_math``: float32 sin / cos / tanh as branch-free polynomials (``lanes.POLY``: error
    below 3e-7, against libdevice's ~300 instructions a call, which dominate the kernel's compile);
    float64 is unaffected; ``constants``: ``{parameter leaf index: one case's value}`` (:func:`uniform_leaves`)
    compiled into the kernel as constants, folded on the host with the step's other constants, and neither
    loaded nor carried; the caller vouches that every case of the batch holds that value (the chunk's
    results are those of the batch with it). A measured option: each set of values is a kernel of its own."""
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
        all_p = jax.tree_util.tree_leaves(p)
        fixed = {i: lanes.const_array(np.asarray(v, all_p[i].dtype)) for i, v in (constants or {}).items()}
        for i, v in fixed.items():
            if v.shape != tuple(all_p[i].shape[1:]):
                raise ValueError(f"constants[{i}]: shape {v.shape}, the leaf's case shape is {all_p[i].shape[1:]}")
        p_leaves = [x for i, x in enumerate(all_p) if i not in fixed]  # the leaves loaded as data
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

        gpu = jax.devices()[0].platform == "gpu" if interpret is None else not interpret

        def kernel(pf, pi, cf, ci, *outs):
            of, oi = outs[0], outs[1]
            crows = {"f": _split_rows(cf[...]), "i": _split_rows(ci[...])}
            state = _flat(_arrays(crows, c_lay), c_lay, blk)
            # the parameters: read once, carried through the loops as (rows of f, rows of i)
            pcarry = (tuple(_split_rows(pf[...])[:p_rows["f"]]), tuple(_split_rows(pi[...])[:p_rows["i"]]))
            keep = (lambda pc: pc) if not gpu else (lambda pc: jax.tree_util.tree_map(_opaque, pc))

            def p_arrays(pc):
                data = iter(_arrays({"f": list(pc[0]), "i": list(pc[1])}, p_lay))
                return [fixed[i] if i in fixed else next(data) for i in range(len(all_p))]

            def advance(flat, pc):
                new = lanes.run(closed, p_arrays(pc) + _unflat(flat, c_lay), blk, poly_math)
                return _flat(new, c_lay, blk)

            def steps(k, flat, pc):
                """Up to k steps; a block whose cases have all ended stops (the step freezes them anyway)."""
                def cond(c):
                    i, f, q = c
                    s_arr = _unflat(list(f), c_lay)[:n_s]
                    stop = lanes.run(stop_closed, p_arrays(q) + s_arr, blk, poly_math)[0][()]
                    # some case of the block still going: min over the lanes (a reduction every backend has)
                    going = jnp.min(lanes.vector(stop, blk, jnp.bool_).astype(jnp.int32)) == 0
                    return (i < k) & going

                def body(c):
                    i, f, q = c
                    return i + 1, tuple(advance(list(f), q)), keep(q)

                out = jax.lax.while_loop(cond, body, (jnp.int32(0), tuple(flat), pc))
                return out[1], out[2]

            if recorder is None:
                state, _ = steps(chunk_steps, state, pcarry)
            else:
                rrefs = {"f": outs[2], "i": outs[3]}
                rec_pad = {k: [jnp.zeros((blk,), rrefs[k].dtype)] * rrefs[k].shape[0] for k in "fi"}

                def sample(j, c):
                    flat, pc = steps(recorder.every, c[0], c[1])
                    s_arr = _unflat(list(flat), c_lay)[:n_s]
                    rec = lanes.run(rec_closed, p_arrays(pc) + s_arr, blk, poly_math)
                    rows = _into_rows(rec_pad, _flat(rec, rec_lay, blk), rec_lay)
                    for k in "fi":
                        rrefs[k][:, j, :] = _join_rows(rows[k])
                    return tuple(flat), keep(pc)

                state = jax.lax.fori_loop(0, samples, sample, (tuple(state), pcarry))[0]
            rows = _into_rows(crows, list(state), c_lay)
            of[...] = _join_rows(rows["f"])
            oi[...] = _join_rows(rows["i"])

        packed_p = {k: _pack(p_leaves, p_lay, p_rows[k], k, fdt if k == "f" else INT, blk, nblocks, n) for k in "fi"}
        packed_c = {k: _pack(c_leaves, c_lay, c_rows[k], k, fdt if k == "f" else INT, blk, nblocks, n) for k in "fi"}
        spec = lambda a: pl.BlockSpec((None, a.shape[1], blk), lambda j: (j, 0, 0))
        out_shape = [jax.ShapeDtypeStruct(packed_c[k].shape, packed_c[k].dtype) for k in "fi"]
        out_specs = [spec(packed_c[k]) for k in "fi"]
        if recorder is not None:
            for k in "fi":
                shape = (nblocks, _padded_rows(rec_rows[k]), _padded_rows(samples), blk)  # power-of-two blocks
                out_shape.append(jax.ShapeDtypeStruct(shape, fdt if k == "f" else INT))
                out_specs.append(pl.BlockSpec((None, shape[1], shape[2], blk), lambda j: (j, 0, 0, 0)))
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
