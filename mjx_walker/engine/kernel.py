"""The fused backend (``sim.backend = "pallas"``): a whole chunk of steps as one Pallas kernel.

``make_chunk`` runs a chunk as a ``fori_loop`` over ``vmap`` of the one-case step: XLA compiles each
step into a few dozen GPU kernels (about 26 for the planar walker), and the batch waits for each
launch, about 100 us a step whatever the batch. Here the same one-case step (``chunk.case_step``,
the equations of ``model``) becomes the body of one kernel:

- the batch is laid out as structure of arrays: every scalar of every state and parameter leaf is a
  row of one (rows, cases) array of integers as wide as the floats (:func:`_container`: int32 for
  float32), the state's float rows, its integer and flag rows, then the parameters' float and integer
  rows; a float row holds the float's bits (a bitcast, both ways), an integer row its value;
- one program runs a block of ``block`` cases; it reads its block with one load, splits it into rows in
  registers (the float rows bitcast back), steps ``chunk_steps`` times in a loop inside the kernel
  (``lanes``: the step's jaxpr interpreted on (block,) vectors, so every quantity is one register per
  thread), and writes the state (and snapshots; not the parameters) back with one store of one block:
  Triton's compile time grows with the number of loads and stores (:func:`_split_rows` says why);
- the parameters are read once and carried through the loop (:func:`_opaque` says why it must look
  changed to the compiler);
- a block whose cases have all ended stops stepping (the step freezes an ended case, so stopping is
  exact); the engine's compaction between chunks drops ended cases as with the XLA backend;
- with a recorder, the recorded pytree is computed in the kernel every ``every`` steps and written to
  one (rows, samples, cases) output, packed as the state (one store a sample, in the sample loop).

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


def _container(fdt):
    """The dtype of the packed blocks: the integer as wide as the floats ``fdt`` (int32 for float32).

    Why integers: a float row goes in as its bits (a bitcast, exact whatever the value) and an integer
    row as its value (int32 into int64 is exact), whereas small integers stored as float32 bits would be
    denormals, which the GPU may flush to zero."""
    size = np.dtype(fdt).itemsize
    if size not in (4, 8):
        raise ValueError(f"{np.dtype(fdt)} floats: the fused kernel packs float32 or float64")
    return jnp.dtype(jnp.int32 if size == 4 else jnp.int64)


def _to_container(x, cdt):
    """``x`` (floats of the container's width, or integers) as the container dtype ``cdt``: a float's bits,
    an integer's value."""
    if jnp.issubdtype(x.dtype, jnp.floating):
        return jax.lax.bitcast_convert_type(x, cdt)
    return x if x.dtype == cdt else x.astype(cdt)


def _from_container(x, dtype):
    """The inverse of :func:`_to_container`: ``x`` (the container dtype) as ``dtype`` (the row's kind's)."""
    if jnp.issubdtype(dtype, jnp.floating):
        return jax.lax.bitcast_convert_type(x, dtype)
    return x if x.dtype == dtype else x.astype(dtype)


def _segment(leaves, layout, kind, dtype, n):
    """(n, rows of ``kind``) of the batched leaves of ``kind``, every scalar of a leaf a column, as ``dtype``."""
    parts = [x.reshape(n, -1).astype(dtype) for x, lf in zip(leaves, layout) if lf.kind == kind and lf.size]
    return jnp.concatenate(parts, axis=1) if parts else jnp.zeros((n, 0), dtype)


def _pack(segments, cdt, blk, nblocks, n):
    """(nblocks, rows, blk) of the (n, k) ``segments``, one after another as rows of the container dtype
    ``cdt`` (rows padded to a power of two): block j holds cases j*blk.. as lanes; the last case repeated
    into the padding lanes. (A block's strides do not depend on the number of blocks, so one compiled
    kernel serves every batch size of a block size.)"""
    a = jnp.concatenate([_to_container(x, cdt) for x in segments], axis=1)
    a = jnp.pad(a, ((0, 0), (0, _padded_rows(a.shape[1]) - a.shape[1])))
    a = jnp.pad(a, ((0, nblocks * blk - n), (0, 0)), mode="edge")
    return jnp.transpose(a.reshape(nblocks, blk, -1), (0, 2, 1))


def _rows_of(a, n):
    """(rows, n) from a packed (nblocks, rows, blk) array."""
    nb, rows, blk = a.shape
    return jnp.transpose(a, (1, 0, 2)).reshape(rows, nb * blk)[:, :n]


def _kinds(a, rows: dict, fdt) -> dict:
    """``{"f": float rows, "i": integer rows}`` of the container rows ``a`` (rows first) holding ``rows["f"]``
    float rows and then ``rows["i"]`` integer rows (any further rows: padding)."""
    nf, ni = rows["f"], rows["i"]
    return {"f": _from_container(a[:nf], fdt), "i": _from_container(a[nf:nf + ni], INT)}


def _unpack(rows: dict, layout, n):
    """The batched leaves from ``{kind: (rows, n)}``."""
    return [rows[lf.kind][lf.row:lf.row + lf.size].T.reshape((n,) + lf.shape).astype(lf.dtype) for lf in layout]


def _split_rows(x) -> list:
    """The rows of a (rows, block) value as (block,) vectors (``rows`` a power of two).

    Why one block, loaded once (and one block stored once): Triton's coalescing pass walks, for every
    load and store of a tensor of pointers, the slice of operations connected to it, and with the step
    loop in that slice each walk spans the whole kernel: the compile time grows with the number of loads
    and stores times the kernel's size squared. So the kernel reads one block (the state's and the
    parameters' rows, floats and integers, in one integer container: :func:`_container`) with one load
    and splits it into rows in registers, and writes the state with one store of one block; with a
    load per row (hundreds) the compile took many minutes. The split runs once per launch, outside the
    step loop."""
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


def _container_rows(rows: dict, cdt, blk) -> list:
    """``rows`` (kind -> list of (block,) vectors) as one list of container rows, float rows then integer rows,
    zero rows added up to a power of two (:func:`_join_rows`'s input)."""
    out = [_to_container(v, cdt) for k in "fi" for v in rows[k]]
    return out + [jnp.zeros((blk,), cdt)] * (_padded_rows(len(out)) - len(out))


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


def block_size(cases: int, limit: int = 128, units: int | None = None) -> int:
    """Cases per program: the batch rounded up to a power of two, from 32 (a warp) up to ``limit``; with
    ``units`` (the GPU's multiprocessors), halved (down to 32) while the blocks would fill fewer than half of
    them.

    Why: a block's step takes about as long with 32 cases as with 128 (each warp of a block issues on its own
    scheduler of one multiprocessor), so where the batch is too small to fill the GPU (a calibration's 2,048
    cases are 16 blocks of 128 for 132 multiprocessors on an H100), smaller blocks spread its cases over more
    multiprocessors, and a block whose cases have all ended stops sooner."""
    blk = max(32, min(limit, 1 << max(0, math.ceil(math.log2(max(cases, 1))))))
    while units and blk > 32 and 2 * -(-cases // blk) < units:
        blk //= 2
    return blk


def gpu_units() -> int | None:
    """The first device's multiprocessors where it is a GPU that tells (``Device.core_count``), else None."""
    d = jax.devices()[0]
    return getattr(d, "core_count", None) if d.platform == "gpu" else None


def default_block(cases: int) -> int:
    """The fused kernel's cases per program for a batch of ``cases`` on this process's devices."""
    return block_size(cases, units=gpu_units())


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

    ``block``: cases per program (None: :func:`default_block`); ``interpret``: Pallas interpret mode (None:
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
        blk = block or default_block(n)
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
        cdt = _container(fdt)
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

        n_c = c_rows["f"] + c_rows["i"]  # the state's rows, then the parameters' (module doc)

        def kernel(x, *outs):
            rows = _split_rows(x[...])  # the one load: the block of the state and the parameters

            def kinds(at, count):
                """The ``count["f"]`` float rows from row ``at``, then the ``count["i"]`` integer rows."""
                f, i = rows[at:at + count["f"]], rows[at + count["f"]:at + count["f"] + count["i"]]
                return {"f": [_from_container(v, fdt) for v in f], "i": [_from_container(v, INT) for v in i]}

            crows = kinds(0, c_rows)
            state = _flat(_arrays(crows, c_lay), c_lay, blk)
            # the parameters: read once, carried through the loops as (rows of f, rows of i)
            prows = kinds(n_c, p_rows)
            pcarry = (tuple(prows["f"]), tuple(prows["i"]))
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
                rec_pad = {"f": [jnp.zeros((blk,), fdt)] * rec_rows["f"], "i": [jnp.zeros((blk,), INT)] * rec_rows["i"]}

                def sample(j, c):
                    flat, pc = steps(recorder.every, c[0], c[1])
                    s_arr = _unflat(list(flat), c_lay)[:n_s]
                    rec = lanes.run(rec_closed, p_arrays(pc) + s_arr, blk, poly_math)
                    rows = _into_rows(rec_pad, _flat(rec, rec_lay, blk), rec_lay)
                    outs[1][:, j, :] = _join_rows(_container_rows(rows, cdt, blk))  # the sample's one store
                    return tuple(flat), keep(pc)

                state = jax.lax.fori_loop(0, samples, sample, (tuple(state), pcarry))[0]
            # the one store: the state's rows (not the parameters'), as they were loaded
            outs[0][...] = _join_rows(_container_rows(_into_rows(crows, list(state), c_lay), cdt, blk))

        seg = lambda leaves, lay, k: _segment(leaves, lay, k, fdt if k == "f" else INT, n)
        packed = _pack([seg(c_leaves, c_lay, "f"), seg(c_leaves, c_lay, "i"), seg(p_leaves, p_lay, "f"),
                        seg(p_leaves, p_lay, "i")], cdt, blk, nblocks, n)
        spec = lambda rows: pl.BlockSpec((None, rows, blk), lambda j: (j, 0, 0))
        # the output holds the state's rows only, so it is shorter than the input: no aliasing
        out_shape = [jax.ShapeDtypeStruct((nblocks, _padded_rows(n_c), blk), cdt)]
        out_specs = [spec(_padded_rows(n_c))]
        if recorder is not None:
            # power-of-two blocks: the records' float rows, then their integer rows
            shape = (nblocks, _padded_rows(rec_rows["f"] + rec_rows["i"]), _padded_rows(samples), blk)
            out_shape.append(jax.ShapeDtypeStruct(shape, cdt))
            out_specs.append(pl.BlockSpec((None, shape[1], shape[2], blk), lambda j: (j, 0, 0, 0)))
        kw = {}
        if gpu:
            from jax.experimental.pallas import triton as pltriton
            kw["compiler_params"] = pltriton.CompilerParams(num_warps=max(1, blk // 32), num_stages=1)
        call = pl.pallas_call(kernel, out_shape=tuple(out_shape), grid=(nblocks,),
                              in_specs=[spec(packed.shape[1])], out_specs=tuple(out_specs),
                              interpret=not gpu, **kw)
        res = call(packed)
        s_new, snap_new = jax.tree_util.tree_unflatten(c_tree, _unpack(_kinds(_rows_of(res[0], n), c_rows, fdt),
                                                                        c_lay, n))
        records = None
        if recorder is not None:
            rec = []
            r = _kinds(jnp.transpose(res[1], (1, 0, 2, 3)), rec_rows, fdt)  # kind -> (rows, nblocks, samples, blk)
            for lf in rec_lay:
                a = r[lf.kind][lf.row:lf.row + lf.size, :, :samples]  # (size, nblocks, samples, blk)
                a = jnp.transpose(a, (1, 3, 2, 0)).reshape(nblocks * blk, samples, lf.size)[:n]
                a = a.reshape((n, samples) + lf.shape)
                rec.append(a.astype(lf.dtype))
            records = jax.tree_util.tree_unflatten(rec_tree, rec)
        return s_new, snap_new, records

    return chunk
