"""A step function of one case, run on a block of cases as flat lane vectors (the fused kernel's body).

The walker's step is written for one case: small arrays (qpos (9,), the mass matrix (9, 9), the sole
points (2, 4)) and unrolled element-wise formulas. A GPU kernel over a block of cases wants the
opposite shape: every quantity a vector over the block's cases ("lanes"), one register per thread,
and nothing else. :func:`run` gets there without a second copy of the equations: it traces the
one-case function to its jaxpr and interprets that jaxpr on *lane arrays* -- numpy object arrays of
the per-case shape whose elements are (lanes,) vectors (or host constants). Then

- an element-wise primitive applies per element, on vectors (a jaxpr's element-wise operands have the
  same shape, apart from scalars);
- a rearrangement (slice, squeeze, reshape, broadcast, concatenate, stack, pad, rev, transpose) moves
  elements and emits no operation at all;
- a reduction is a chain of element-wise operations, in index order;
- an index that is data (a delay buffer's slot) is a chain of selects over the static candidates;
- an operation on host constants only is evaluated on the host (constant folding).

What comes out is straight-line code over (lanes,) vectors: inside a Pallas kernel, one fused program;
outside one (tests), ordinary vectorized JAX. A primitive the interpreter does not know raises
:class:`NotImplementedError` naming it, at trace time.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

ELEMENTWISE = frozenset("""
abs acos acosh add and asin asinh atan atan2 atanh cbrt ceil clamp convert_element_type cos cosh div eq erf
erf_inv erfc exp exp2 expm1 floor ge gt imag integer_pow is_finite le log log1p logistic lt max min mul ne neg
nextafter not or pow real reduce_precision rem round rsqrt select_n shift_left shift_right_arithmetic
shift_right_logical sign sin sinh sqrt square sub tan tanh xor copy copy_p
""".split())

REDUCTIONS = {"reduce_sum": "add", "reduce_max": "max", "reduce_min": "min", "reduce_and": "and",
              "reduce_or": "or", "reduce_prod": "mul"}


def is_const(e) -> bool:
    """Whether a lane-array element is a host constant (a numpy scalar), not a vector."""
    return isinstance(e, (np.generic, np.ndarray))


def const_array(value, dtype=None) -> np.ndarray:
    """A host array as a lane array of numpy scalars."""
    a = np.asarray(value, dtype)
    out = np.empty(a.shape, object)
    for idx in np.ndindex(a.shape):
        out[idx] = a[idx][()]
    return out


def vector(e, lanes: int, dtype) -> jax.Array:
    """Element ``e`` as a (lanes,) vector of ``dtype``."""
    if is_const(e):
        return jnp.full((lanes,), e, dtype)
    return e if e.dtype == dtype else e.astype(dtype)


def _shortcut(name: str, elems, dtype):
    """The result of an element-wise operation with a neutral or absorbing constant operand, without the
    operation (None: no shortcut): x * 1, x + 0, x - 0, x / 1, select with a constant predicate, and / or
    with a constant flag; x * 0 is 0. The walker's formulas multiply by many constant 0/1 masks (Jacobian
    columns of dofs that do not move a point, sign vectors): about half of the step's operations. For finite
    x the results are exact up to the sign of a zero (x * 0 is +0 also for x < 0, and -0 + 0 stays -0); a
    non-finite x * 0 is 0, not NaN (a NaN state is still flagged: the outcome rules test qpos and qvel)."""
    def val(e):
        return np.asarray(e).item() if is_const(e) else None

    def same(e):  # e as the result, if it already has the result's dtype
        return e if (not is_const(e) and e.dtype == dtype) else None

    if name in ("mul", "add", "sub", "div", "and", "or") and len(elems) == 2:
        a, b = elems
        va, vb = val(a), val(b)
        floating = jnp.issubdtype(dtype, jnp.floating)
        if name == "mul":
            if vb == 1:
                return same(a)
            if va == 1:
                return same(b)
            if floating and (va == 0 or vb == 0):
                return np.asarray(0, dtype)[()]
        elif name == "add":
            if vb == 0 and vb is not None:
                return same(a)
            if va == 0 and va is not None:
                return same(b)
        elif name in ("sub", "div"):
            if vb == (0 if name == "sub" else 1) and vb is not None:
                return same(a)
        elif dtype == np.bool_:
            for k, v in ((0, va), (1, vb)):
                if v is None:
                    continue
                other = elems[1 - k]
                if name == "and":
                    return same(other) if v else np.asarray(False)[()]
                return np.asarray(True)[()] if v else same(other)
    if name == "select_n" and is_const(elems[0]):
        pick = elems[1 + int(np.asarray(elems[0]).item())]
        return pick if is_const(pick) or pick.dtype == dtype else None
    return None


def _is_finite(it, x):
    """is_finite(x) as x - x == 0 (NaN for NaN and +-inf, 0 otherwise): the same predicate, in operations
    every kernel backend lowers."""
    return it.binop("eq", it.binop("sub", x, x, x.dtype), np.asarray(0, x.dtype)[()], np.bool_)


def _sign(it, x):
    """sign(x) as selects: +1 above 0, -1 below, x itself otherwise (keeps +-0 and NaN, as lax.sign)."""
    dt = x.dtype
    one, zero = np.asarray(1, dt)[()], np.asarray(0, dt)[()]
    if jnp.issubdtype(dt, jnp.unsignedinteger):
        return it.select(it.binop("gt", x, zero, np.bool_), one, zero, dt)
    neg = it.select(it.binop("lt", x, zero, np.bool_), np.asarray(-1, dt)[()], x if jnp.issubdtype(dt, jnp.floating)
                    else zero, dt)
    return it.select(it.binop("gt", x, zero, np.bool_), one, neg, dt)


def _lowest(dtype):
    return -np.inf if jnp.issubdtype(dtype, jnp.floating) else np.iinfo(dtype).min


def _highest(dtype):
    return np.inf if jnp.issubdtype(dtype, jnp.floating) else np.iinfo(dtype).max


_REWRITES = {"is_finite": _is_finite, "sign": _sign}
"""Element-wise primitives computed from others on vectors (the Triton lowering lacks or mistreats them)."""

# -- branch-free float32 sin, cos and tanh ------------------------------------------------------------
# On a GPU, Triton calls libdevice for sin / cos / tanh: about 300 instructions each with a slow path for
# huge arguments (Payne-Hanek), inlined at every call. The walker's step has about 130 of them (link angles,
# Fourier references, force-length curves), which makes the kernel several times longer to compile than
# its arithmetic. The walker's arguments are small (|x| < 1e3 rad), so a Cody-Waite reduction to [-pi, pi],
# a fold to [-pi/2, pi/2] and a Taylor polynomial give float32 accuracy (error < 3e-7) in about 15
# branch-free operations. float32 only: in float64 the libdevice / XLA functions stay.
_TWO_PI_HI = 6.28125  # 9 significant bits: k * _TWO_PI_HI is exact for |k| < 2**15
_TWO_PI_LO = 2.0 * np.pi - 6.28125
_SIN_TAYLOR = tuple((-1.0) ** k / float(np.prod(np.arange(1, 2 * k + 2))) for k in range(6))  # x^1 .. x^11
_COS_TAYLOR = tuple((-1.0) ** k / float(np.prod(np.arange(1, 2 * k + 1))) for k in range(7))  # x^0 .. x^12


def _reduce_2pi(x):
    """x - 2 pi k in [-pi, pi] (k = round(x / 2 pi); two-part constant, so exact for |x| < 1e4)."""
    f32 = jnp.float32
    k = jnp.floor(x * f32(1.0 / (2.0 * np.pi)) + f32(0.5))
    return (x - k * f32(_TWO_PI_HI)) - k * f32(_TWO_PI_LO)


def _horner(z, coeffs):
    acc = jnp.full_like(z, jnp.float32(coeffs[-1]))
    for c in coeffs[-2::-1]:
        acc = acc * z + jnp.float32(c)
    return acc


def poly_sin(x):
    """sin(x) for float32 (|x| < 1e4) in branch-free operations (see above)."""
    half_pi, pi = jnp.float32(np.pi / 2), jnp.float32(np.pi)
    r = _reduce_2pi(x)
    # sin(pi - r) = sin(r); -pi as its own constant (a negated constant does not lower in Triton)
    a = jnp.where(r > half_pi, pi - r, jnp.where(r < jnp.float32(-np.pi / 2), jnp.float32(-np.pi) - r, r))
    return a * _horner(a * a, _SIN_TAYLOR)


def poly_cos(x):
    """cos(x) for float32 (|x| < 1e4) in branch-free operations (see above)."""
    half_pi, pi = jnp.float32(np.pi / 2), jnp.float32(np.pi)
    a = jnp.abs(_reduce_2pi(x))
    far = a > half_pi
    b = jnp.where(far, pi - a, a)  # cos(pi - a) = -cos(a)
    c = _horner(b * b, _COS_TAYLOR)
    return jnp.where(far, -c, c)


def poly_tanh(x):
    """tanh(x) for float32 as (1 - e) / (1 + e), e = exp(-2 |x|), with the sign of x (exp is cheap on a
    GPU: one ex2 instruction and a reduction; absolute error < 2e-7)."""
    e = jnp.exp(jnp.float32(-2.0) * jnp.abs(x))
    y = (jnp.float32(1.0) - e) / (jnp.float32(1.0) + e)
    return jnp.where(x < 0, -y, y)


POLY = {"sin": poly_sin, "cos": poly_cos, "tanh": poly_tanh}
"""float32 element-wise functions replaced by :data:`POLY` when :func:`run` is asked for ``poly_math``."""


_NUMPY_FOLDS = {"add": np.add, "sub": np.subtract, "mul": np.multiply, "eq": np.equal,
                "ne": np.not_equal, "lt": np.less, "le": np.less_equal, "gt": np.greater, "ge": np.greater_equal}
"""Primitives a constant fold computes in numpy: IEEE operations rounded once (or exact), so numpy's result is
XLA's bit for bit (with subnormal operands and results flushed to zero, as XLA's CPU computes them)."""


def _flushed(x: np.ndarray) -> np.ndarray:
    """A float's subnormal values as zeros of their sign, as XLA's host CPU computes (flush to zero)."""
    if not np.issubdtype(x.dtype, np.floating):
        return x
    return np.where(np.abs(x) < np.finfo(x.dtype).tiny, np.copysign(np.zeros_like(x), x), x).astype(x.dtype)


def fold(prim, params, elems, dtype):
    """``prim`` on host constants (a constant fold), as a host scalar of ``dtype``: the operations of
    :data:`_NUMPY_FOLDS`, a ``neg``, a ``select_n`` and the conversions between floats or between integers and
    booleans in numpy; any other on the host CPU's XLA. Not on the default device: on a
    GPU every fold was a transfer there and back and each new signature a compile, seconds of a kernel's
    lowering (2,161 folds in the fig5 kernel's)."""
    # each operand as jnp.asarray makes it (a float64 host constant is float32 without x64), then the operation
    xs = [np.asarray(e) for e in elems]
    xs = [x.astype(jax.dtypes.canonicalize_dtype(x.dtype)) for x in xs]
    name = prim.name
    np_fn = _NUMPY_FOLDS.get(name)
    if np_fn is not None and not (name == "mul" and params.get("out_dtype") not in (None, xs[0].dtype)):
        with np.errstate(all="ignore"):  # (integer wrap-around, inf and NaN as XLA gives them)
            return _flushed(np.asarray(np_fn(*[_flushed(x) for x in xs])).astype(dtype))[()]
    if name == "neg":  # (a sign flip: XLA's CPU flushes no subnormal here)
        return np.negative(xs[0]).astype(dtype)[()]
    if name == "select_n":
        return xs[1 + int(xs[0])].astype(dtype)[()]
    if name == "convert_element_type" and np.issubdtype(xs[0].dtype, np.floating) == np.issubdtype(dtype, np.floating):
        x = xs[0]
        if x.dtype == np.dtype(dtype):
            return x[()]
        return _flushed(_flushed(x).astype(dtype))[()]  # (flushed in and out, as between floats XLA's CPU does)
    with jax.ensure_compile_time_eval(), jax.default_device(jax.local_devices(backend="cpu")[0]):
        out = prim.bind(*[jnp.asarray(x) for x in xs], **params)
    return np.asarray(out).astype(dtype)[()]


class _Interp:
    def __init__(self, lanes: int, poly_math: bool = False):
        self.lanes = lanes
        self.poly_math = poly_math

    # -- element-wise ----------------------------------------------------------------------------
    def apply(self, prim, params, elems, dtype):
        if all(is_const(e) for e in elems):
            return fold(prim, params, elems, dtype)
        short = _shortcut(prim.name, elems, dtype)
        if short is not None:
            return short
        vecs = [vector(e, self.lanes, np.asarray(e).dtype if is_const(e) else e.dtype) for e in elems]
        if self.poly_math and prim.name in POLY and dtype == np.float32:
            return POLY[prim.name](vecs[0])
        if prim.name in ("max", "min") and jnp.issubdtype(dtype, jnp.floating):
            # Triton lowers a float max / min to maxnum / minnum, which drop a NaN operand; XLA's propagate
            # it. Keep XLA's: where either is NaN, their sum (NaN).
            x, y = vecs
            nan = jax.lax.ne_p.bind(x, x) | jax.lax.ne_p.bind(y, y)
            return jax.lax.select_n_p.bind(nan, prim.bind(x, y), x + y)
        if prim.name == "select_n" and (len(vecs) > 3 or vecs[0].dtype != jnp.bool_):
            # an integer case index (or more than two cases) as two-way selects on bool predicates
            which, cases = vecs[0], vecs[1:]
            out = cases[0]
            for k in range(1, len(cases)):
                out = jax.lax.select_n_p.bind(which == k, out, cases[k])
            return out
        return prim.bind(*vecs, **params)

    def elementwise(self, eqn, ins):
        out_aval = eqn.outvars[0].aval
        shape = out_aval.shape
        ins = [np.broadcast_to(a, shape) if a.shape != shape else a for a in ins]
        out = np.empty(shape, object)
        rewrite = _REWRITES.get(eqn.primitive.name)
        for idx in np.ndindex(shape):
            elems = [a[idx] for a in ins]
            if rewrite is not None and not all(is_const(e) for e in elems):
                out[idx] = rewrite(self, *elems)
            else:
                out[idx] = self.apply(eqn.primitive, eqn.params, elems, out_aval.dtype)
        return [out]

    def binop(self, name: str, a, b, dtype):
        return self.apply(getattr(jax.lax, f"{name}_p"), {}, [a, b], dtype)

    def select(self, pred, on_true, on_false, dtype):
        """``pred ? on_true : on_false`` (``select_n`` takes the false case first)."""
        return self.apply(jax.lax.select_n_p, {}, [pred, on_false, on_true], dtype)

    # -- data-dependent indices ------------------------------------------------------------------
    def clamp_index(self, i, hi: int):
        """A start index as JAX clamps it: into [0, hi]."""
        dt = np.asarray(i).dtype if is_const(i) else i.dtype
        lo_c, hi_c = np.asarray(0, dt)[()], np.asarray(hi, dt)[()]
        return self.binop("min", self.binop("max", i, lo_c, dt), hi_c, dt)

    def candidates(self, index, hi: int, clamp: bool = True):
        """[(start, predicate)] for a start index: one static start if the index is a constant, else every
        start 0..hi with the predicate ``index == start``. ``clamp``: the index clamped into [0, hi] first,
        as dynamic slices do; otherwise an index out of range matches no start (a scatter's dropped
        update)."""
        if is_const(index):
            c = int(index)
            if clamp:
                return [(min(max(c, 0), hi), None)]
            return [(c, None)] if 0 <= c <= hi else []
        i = self.clamp_index(index, hi) if clamp else index
        return [(c, self.binop("eq", i, np.asarray(c, i.dtype)[()], np.bool_)) for c in range(hi + 1)]

    def dynamic_slice(self, eqn, ins):
        operand, starts = ins[0], [a[()] for a in ins[1:]]
        sizes = eqn.params["slice_sizes"]
        dtype = eqn.outvars[0].aval.dtype
        per_axis = [self.candidates(s, operand.shape[ax] - sizes[ax]) for ax, s in enumerate(starts)]
        return [self._select_windows(operand, per_axis, sizes, dtype)]

    def _combine(self, per_axis):
        """[(start per axis, predicate)] over every combination of the axes' candidates, the predicates
        and-ed (None: always; one axis is dynamic in practice, a ring buffer's slot)."""
        combos = [((), None)]
        for cands in per_axis:
            combos = [(st + (c,), q if p is None else (p if q is None else self.binop("and", p, q, np.bool_)))
                      for st, p in combos for c, q in cands]
        return combos

    def _select_windows(self, operand, per_axis, sizes, dtype):
        """The window of ``sizes`` at the start given per axis by candidates: a select chain over the
        combinations."""
        combos = self._combine(per_axis)
        window = lambda st: operand[tuple(slice(c, c + n) for c, n in zip(st, sizes))]
        out = window(combos[-1][0]).copy()
        for starts, pred in reversed(combos[:-1]):
            win = window(starts)
            for idx in np.ndindex(out.shape):
                out[idx] = self.select(pred, win[idx], out[idx], dtype)
        return out

    def dynamic_update_slice(self, eqn, ins):
        operand, update, starts = ins[0], ins[1], [a[()] for a in ins[2:]]
        dtype = eqn.outvars[0].aval.dtype
        return [self._update_windows(operand, update, starts, dtype)]

    def _update_windows(self, operand, update, starts, dtype, clamp: bool = True):
        per_axis = [self.candidates(s, operand.shape[ax] - update.shape[ax], clamp) for ax, s in enumerate(starts)]
        out = operand.copy()
        for idx in np.ndindex(operand.shape):
            # the candidate starts whose window covers idx, per axis; none on some axis: idx keeps its value
            parts = [[(c, q) for c, q in cands if c <= idx[ax] < c + update.shape[ax]] for ax, cands in enumerate(per_axis)]
            if not all(parts):
                continue
            val = out[idx]
            for st, pred in self._combine(parts):
                u = update[tuple(i - c for i, c in zip(idx, st))]
                val = u if pred is None else self.select(pred, u, val, dtype)
            out[idx] = val
        return out

    def scatter(self, eqn, ins):
        """``x.at[i].set(v)``: one scatter index vector, no batching dims (what ``delays.write`` emits)."""
        operand, indices, updates = ins
        dn = eqn.params["dimension_numbers"]
        if eqn.primitive.name != "scatter" or dn.operand_batching_dims or indices.ndim != 1:
            raise NotImplementedError(f"lanes: {eqn.primitive.name} with {dn} and indices {indices.shape}")
        # the update's window, with the inserted (size-1) operand dims put back
        window_shape = []
        it = iter(updates.shape)
        for ax in range(operand.ndim):
            window_shape.append(1 if ax in dn.inserted_window_dims else next(it))
        update = updates.reshape(window_shape)
        starts = [np.asarray(0, np.int32)[()]] * operand.ndim
        for k, ax in enumerate(dn.scatter_dims_to_operand_dims):
            starts[ax] = indices[k]
        # FILL_OR_DROP (jnp's default for .at[].set) drops a window out of range; CLIP clamps it
        clamp = str(eqn.params["mode"]).endswith("CLIP")
        return [self._update_windows(operand, update, starts, eqn.outvars[0].aval.dtype, clamp)]

    # -- the jaxpr -------------------------------------------------------------------------------
    def eval(self, jaxpr: jcore.Jaxpr, consts: Sequence[Any], args: Sequence[np.ndarray]) -> list[np.ndarray]:
        env: dict = {}

        def read(v):
            if isinstance(v, jcore.Literal):
                return const_array(v.val, v.aval.dtype)
            return env[v]

        for v, c in zip(jaxpr.constvars, consts):  # lane arrays already (run, _closed)
            env[v] = c
        for v, a in zip(jaxpr.invars, args):
            env[v] = a
        for eqn in jaxpr.eqns:
            outs = self.eqn(eqn, [read(v) for v in eqn.invars])
            for v, o in zip(eqn.outvars, outs):
                if not isinstance(v, jcore.DropVar):
                    if o.shape != tuple(v.aval.shape):
                        raise AssertionError(f"lanes: {eqn.primitive.name} gave shape {o.shape}, not {v.aval.shape}")
                    env[v] = o
        return [read(v) for v in jaxpr.outvars]

    def eqn(self, eqn, ins):
        name = eqn.primitive.name
        p = eqn.params
        out_shape = tuple(eqn.outvars[0].aval.shape) if eqn.outvars else ()
        if name in ELEMENTWISE:
            return self.elementwise(eqn, ins)
        if name in ("jit", "pjit", "closed_call", "core_call", "remat", "checkpoint"):
            sub = p.get("jaxpr") or p.get("call_jaxpr")
            return self._closed(sub, ins)
        if name in ("custom_jvp_call", "custom_vjp_call", "custom_vjp_call_jaxpr"):
            sub = p.get("call_jaxpr") or p.get("fun_jaxpr")
            return self._closed(sub, ins)
        if name in REDUCTIONS:
            return [self._reduce(REDUCTIONS[name], ins[0], p["axes"], eqn.outvars[0].aval.dtype)]
        if name == "broadcast_in_dim":
            a = ins[0]
            shape = [1] * len(out_shape)
            for i, d in enumerate(p["broadcast_dimensions"]):
                shape[d] = a.shape[i]
            return [np.array(np.broadcast_to(a.reshape(shape), out_shape))]
        if name in ("squeeze", "reshape", "expand_dims"):
            if name == "reshape" and p.get("dimensions") not in (None, ()):
                raise NotImplementedError("lanes: reshape with dimensions")
            return [ins[0].reshape(out_shape)]
        if name == "slice":
            strides = p["strides"] or (1,) * ins[0].ndim
            return [ins[0][tuple(slice(a, b, s) for a, b, s in zip(p["start_indices"], p["limit_indices"], strides))]]
        if name == "concatenate":
            return [np.concatenate(ins, axis=p["dimension"])]
        if name == "stack":
            return [np.stack(ins, axis=p["axis"])]
        if name == "rev":
            return [np.flip(ins[0], axis=tuple(p["dimensions"]))]
        if name == "transpose":
            return [np.transpose(ins[0], p["permutation"])]
        if name == "iota":
            a = np.arange(p["shape"][p["dimension"]], dtype=p["dtype"])
            shape = [1] * len(p["shape"])
            shape[p["dimension"]] = a.size
            return [const_array(np.broadcast_to(a.reshape(shape), p["shape"]))]
        if name == "pad":
            return [self._pad(ins[0], ins[1][()], p["padding_config"])]
        if name == "dynamic_slice":
            return self.dynamic_slice(eqn, ins)
        if name == "dynamic_update_slice":
            return self.dynamic_update_slice(eqn, ins)
        if name.startswith("scatter"):
            return self.scatter(eqn, ins)
        if name == "cond":
            return self.cond(eqn, ins)
        if name == "dot_general":
            return [self._dot(ins[0], ins[1], p["dimension_numbers"], eqn.outvars[0].aval.dtype)]
        raise NotImplementedError(f"lanes: primitive '{name}' is not supported in the fused kernel")

    def cond(self, eqn, ins):
        """``lax.cond`` with a per-lane index: branch 0 for every lane, branch 1 only where some lane of
        the block takes it (one block-uniform ``lax.cond``: a branch inside the kernel, not computed
        when no lane needs it), then each lane's own result. A constant index runs its branch alone.

        Why: a quantity needed at rare steps (the early-acceptance distance, once a stride) put under
        ``lax.cond`` in the one-case step costs the kernel nothing at the other steps. Under ``vmap``
        (the XLA backend) the same ``cond`` becomes a select of both branches, so both backends compute
        the same values."""
        index, ops = ins[0][()], list(ins[1:])
        branches = eqn.params["branches"]
        if is_const(index):
            k = int(np.clip(np.asarray(index).item(), 0, len(branches) - 1))
            return self._closed(branches[k], ops)
        if len(branches) != 2:
            raise NotImplementedError("lanes: a cond of more than two branches on a per-lane index")
        avals = [v.aval for v in eqn.outvars]
        dtypes, shapes = [a.dtype for a in avals], [a.shape for a in avals]
        flat = lambda outs: tuple(flatten(outs, dtypes, self.lanes))
        take = index != 0
        f_out = flat(self._closed(branches[0], ops))
        any_take = jnp.max(take.astype(jnp.int32)) > 0  # a reduction every backend has
        t_out = jax.lax.cond(any_take, lambda: flat(self._closed(branches[1], ops)), lambda: f_out)
        return unflatten([jax.lax.select_n(take, f, t) for f, t in zip(f_out, t_out)], shapes)

    def _closed(self, closed, ins):
        if isinstance(closed, jcore.ClosedJaxpr):
            return self.eval(closed.jaxpr, [const_array(c) for c in closed.consts], ins)
        return self.eval(closed, [], ins)

    def _reduce(self, op: str, a, axes, dtype):
        keep = [ax for ax in range(a.ndim) if ax not in axes]
        moved = np.transpose(a, keep + list(axes))
        flat = moved.reshape(moved.shape[:len(keep)] + (-1,))
        out = np.empty(flat.shape[:-1], object)
        if flat.shape[-1] == 0:  # an empty reduction is the operation's identity
            ident = {"add": 0, "mul": 1, "max": _lowest(dtype), "min": _highest(dtype), "and": True, "or": False}[op]
            for idx in np.ndindex(out.shape):
                out[idx] = np.asarray(ident).astype(dtype)[()]
            return out
        for idx in np.ndindex(out.shape):
            acc = flat[idx + (0,)]
            for k in range(1, flat.shape[-1]):
                acc = self.binop(op, acc, flat[idx + (k,)], dtype)
            out[idx] = acc
        return out

    def _pad(self, a, value, config):
        out = a
        for ax, (lo, hi, interior) in enumerate(config):
            n = out.shape[ax]
            size = lo + hi + n + max(n - 1, 0) * interior
            shape = list(out.shape)
            shape[ax] = max(size, 0)
            new = np.empty(shape, object)
            for pos in np.ndindex(new.shape):  # element by element: the value may be a vector
                new[pos] = value
            for k in range(n):
                dest = lo + k * (interior + 1)
                if 0 <= dest < size:
                    src = [slice(None)] * out.ndim
                    dst = [slice(None)] * out.ndim
                    src[ax], dst[ax] = k, dest
                    new[tuple(dst)] = out[tuple(src)]
            out = new
        return out

    @staticmethod
    def _cast(e, dtype):
        if is_const(e):
            return np.asarray(e).astype(dtype)[()]
        return e if e.dtype == dtype else e.astype(dtype)

    def _dot(self, a, b, dimension_numbers, dtype):
        (ca, cb), (ba, bb) = dimension_numbers
        fa = [d for d in range(a.ndim) if d not in ca and d not in ba]
        fb = [d for d in range(b.ndim) if d not in cb and d not in bb]
        A = np.transpose(a, list(ba) + fa + list(ca))
        B = np.transpose(b, list(bb) + fb + list(cb))
        nb, nfa, nfb = len(ba), len(fa), len(fb)
        kshape = A.shape[nb + nfa:]
        out_shape = A.shape[:nb] + A.shape[nb:nb + nfa] + B.shape[nb:nb + nfb]
        out = np.empty(out_shape, object)
        for idx in np.ndindex(out_shape):
            bi, ai, bj = idx[:nb], idx[nb:nb + nfa], idx[nb + nfa:]
            acc = None
            for k in np.ndindex(kshape):
                term = self.binop("mul", self._cast(A[bi + ai + k], dtype), self._cast(B[bi + bj + k], dtype), dtype)
                acc = term if acc is None else self.binop("add", acc, term, dtype)
            out[idx] = acc if acc is not None else np.asarray(0, dtype)[()]
        return out


def trace(fn: Callable, *example) -> tuple[jcore.ClosedJaxpr, Any]:
    """The closed jaxpr of the one-case function ``fn`` at the (one-case) example arguments, and the
    output tree."""
    closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*example)
    return closed, jax.tree_util.tree_structure(out_shape)


def run(closed: jcore.ClosedJaxpr, args: Sequence[np.ndarray], lanes: int,
        poly_math: bool = False) -> list[np.ndarray]:
    """Evaluate the one-case jaxpr ``closed`` on lane arrays ``args`` (one per flat input, each of the
    input's one-case shape, elements (lanes,) vectors or constants): the outputs as lane arrays.
    ``poly_math``: float32 sin / cos / tanh as the branch-free :data:`POLY` (the GPU kernel's choice)."""
    return _Interp(lanes, poly_math).eval(closed.jaxpr, [const_array(c) for c in closed.consts], list(args))


def flatten(arrays, dtypes, lanes: int) -> list:
    """Every element of the lane ``arrays`` as a (lanes,) vector of its array's dtype, in order."""
    return [vector(e, lanes, dt) for a, dt in zip(arrays, dtypes) for e in np.asarray(a).reshape(-1)]


def unflatten(vecs, shapes) -> list[np.ndarray]:
    """Lane arrays of ``shapes`` from their elements in order (:func:`flatten`'s inverse)."""
    out, k = [], 0
    for shape in shapes:
        a = np.empty(shape, object)
        for idx in np.ndindex(shape):
            a[idx] = vecs[k]
            k += 1
        out.append(a)
    return out


def from_batch(x: jax.Array) -> np.ndarray:
    """A batched leaf (lanes, *shape) as a lane array of (lanes,) vectors (outside a kernel: tests)."""
    shape = x.shape[1:]
    out = np.empty(shape, object)
    for idx in np.ndindex(shape):
        out[idx] = x[(slice(None),) + idx]
    return out


def to_batch(a: np.ndarray, lanes: int, dtype) -> jax.Array:
    """A lane array back to a batched leaf (lanes, *shape) of ``dtype``."""
    if a.size == 0:
        return jnp.zeros((lanes,) + a.shape, dtype)
    flat = [vector(e, lanes, dtype) for e in a.reshape(-1)]
    return jnp.stack(flat, axis=-1).reshape((lanes,) + a.shape)
