"""The fused backend: the lane interpreter (``engine.lanes``) and the Pallas chunk (``engine.kernel``).

The interpreter runs a one-case function's jaxpr on (lanes,) vectors; it must compute what ``vmap``
of the function computes, primitive by primitive (small functions, with data-dependent indices) and
for the walker's whole step. The Pallas chunk (interpret mode on the CPU) must equal the XLA chunk
over a second of walking with pushes in all four reset modes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mjx_walker.config import walker_config as config
from mjx_walker.config.walker_config import ConfigError
from mjx_walker.engine import lanes
from mjx_walker.engine.checkpoint import RolloutInterrupted
from mjx_walker.engine.chunk import Recorder, lean_sample, make_chunk
from mjx_walker.engine.kernel import block_size, make_fused_chunk
from mjx_walker.engine.loop import batch, init_batch
from mjx_walker.model import walker

FAST = {"sim.dynamics": "planar", "sim.dt_s": 0.001, "sim.contact_damping": "implicit"}


def lane_eval(fn, *batched):
    """``fn`` (one case) on batched arguments through the lane interpreter, eagerly (no compile)."""
    case = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), batched)
    closed, tree = lanes.trace(fn, *case)
    n = jax.tree_util.tree_leaves(batched)[0].shape[0]
    outs = lanes.run(closed, [lanes.from_batch(jnp.asarray(x)) for x in jax.tree_util.tree_leaves(batched)], n)
    shapes = jax.eval_shape(jax.vmap(fn), *batched)
    return jax.tree_util.tree_unflatten(tree, [lanes.to_batch(o, n, s.dtype)
                                               for o, s in zip(outs, jax.tree_util.tree_leaves(shapes))])


def assert_trees_equal(a, b, atol=0.0):
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(a)[0], jax.tree_util.tree_leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.dtype == y.dtype, (jax.tree_util.keystr(path), x.shape, y.shape)
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=0, atol=atol, err_msg=jax.tree_util.keystr(path))
        else:
            np.testing.assert_array_equal(x, y, err_msg=jax.tree_util.keystr(path))


def _mixed(x, m, i, buf):
    """A one-case function using every kind of primitive the step uses, and data-dependent indices."""
    y = jnp.stack([jnp.sin(x[0]) * x[1], jnp.cos(x[2]) - x[0], jnp.sqrt(jnp.abs(x[1])) + 1.0])
    z = jnp.concatenate([y, x[::-1], jnp.pad(x[:2], (1, 2))])
    red = jnp.sum(z) + jnp.max(z) - jnp.min(x)
    mat = m @ x + jnp.einsum("ij,ij->i", m, m)
    flag = (jnp.arange(3) == i) & jnp.isfinite(x)
    sel = jnp.where(flag, x, -x).astype(jnp.float32).astype(x.dtype)
    k = i % 5
    window = jax.lax.dynamic_slice(buf, (k, jnp.int32(0)), (2, 3))
    buf2 = buf.at[i].set(x * 2.0)  # scatter (dropped when i is out of range)
    buf3 = jax.lax.dynamic_update_slice(buf, y[None, :], (i, jnp.int32(0)))  # clamped
    ints = (i * 7 + 3) // 2 - jnp.sign(x[0]).astype(jnp.int32)
    clip = buf.at[i].set(x * 3.0, mode="clip")  # scatter, the index clamped
    padded = jax.lax.pad(x, x[1], [(2, -1, 1)])  # a traced padding value, interior and negative padding
    wide = jax.lax.dot_general(m.astype(jnp.float32), x.astype(jnp.float32), (((1,), (0,)), ((), ())),
                               preferred_element_type=jnp.float64)
    empty = jnp.sum(x[:0]) + jnp.max(x[:0], initial=-1.0)
    special = jnp.stack([jnp.sign(x[0] * jnp.inf), jnp.isfinite(x[1] / 0.0).astype(x.dtype),
                         jnp.maximum(jnp.where(i > 2, jnp.nan, x[2]), 0.0), jnp.minimum(x[0], jnp.where(i > 3, jnp.nan, 0.5))])
    picked = jax.lax.select_n(jnp.clip(i, 0, 2), x[0], x[1], x[2])
    return dict(red=red, mat=mat.T, sel=sel, window=window, buf2=buf2, buf3=buf3, ints=ints, clip=clip,
                padded=padded, wide=wide, empty=empty, special=special, picked=picked,
                tanh=jnp.tanh(z[:9]).reshape(3, 3), bits=jnp.any(flag) | (red > 0))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), shift=st.integers(-7, 9))
def test_lanes_equal_vmap_on_every_primitive_kind(seed, shift):
    rng = np.random.default_rng(seed)
    n = 5
    x = rng.normal(size=(n, 3))
    m = rng.normal(size=(n, 3, 3))
    i = (np.arange(n) + shift).astype(np.int32)  # indices in and out of range
    buf = rng.normal(size=(n, 6, 3))
    ref = jax.jit(jax.vmap(_mixed))(x, m, i, buf)
    got = lane_eval(_mixed, x, m, i, buf)
    assert_trees_equal(ref, got, atol=1e-12)


def _branchy(x, i):
    """A one-case function with lax.cond on a per-case predicate (and on a constant one)."""
    far = jax.lax.cond(x[0] > 0.3, lambda: jnp.stack([jnp.sin(x[1]) / x[2], x[0] * 2.0]),
                       lambda: jnp.full((2,), jnp.inf, x.dtype))
    k = jax.lax.cond(i > 2, lambda: i * 3, lambda: -i)
    const = jax.lax.cond(True, lambda: x[1] + 1.0, lambda: x[1] - 1.0)
    return far, k, const


@pytest.mark.parametrize("lo", [-1.0, 0.0, 1.0])  # some lanes take the branch, all of them, none
def test_lanes_cond_equals_vmap(lo):
    """``lax.cond`` on a per-lane predicate: each lane gets its own branch's value, whether some, all or
    no lanes of the block take the second branch (under vmap both run and a select picks)."""
    rng = np.random.default_rng(3)
    n = 6
    x = rng.uniform(lo, lo + 1.0, size=(n, 3))
    x[:, 2] += 2.0
    i = np.arange(n, dtype=np.int32)
    ref = jax.jit(jax.vmap(_branchy))(x, i)
    got = lane_eval(_branchy, x, i)
    assert_trees_equal(ref, got, atol=1e-12)


def test_lanes_name_a_primitive_they_do_not_know():
    with pytest.raises(NotImplementedError, match="cumsum"):
        lane_eval(lambda x: jnp.cumsum(x), np.ones((3, 4)))


def test_lanes_fold_constants_on_the_host():
    """An operation on constants only emits no vector operation: the result is a host scalar."""
    closed, _ = lanes.trace(lambda x: x + jnp.cos(jnp.float64(0.5)) * 2.0, jax.ShapeDtypeStruct((), jnp.float64))
    seen = []

    class Spy(lanes._Interp):
        def apply(self, prim, params, elems, dtype):
            out = super().apply(prim, params, elems, dtype)
            seen.append((prim.name, lanes.is_const(out)))
            return out

    (out,) = Spy(4).eval(closed.jaxpr, [], [lanes.from_batch(jnp.arange(4.0))])
    assert ("cos", True) in seen and ("mul", True) in seen and ("add", False) in seen
    np.testing.assert_allclose(np.asarray(out[()]), np.arange(4.0) + 2 * np.cos(0.5))


_FOLD_VALUES = {np.float32: [0.0, -0.0, 1.0, -2.5, 3.4028235e38, 1.1754944e-38, 1e-45, 0.1, np.inf, -np.inf, np.nan,
                              7.0000005, -123456.79],
                np.float64: [0.0, -0.0, 0.1, 1e-300, 1e-40, -2e-39, 2.0 ** 60 + 1, np.inf, np.nan, -3.0000000000000004],
                np.int32: [0, 1, -1, 7, -8, 2 ** 31 - 1, -2 ** 31], np.bool_: [False, True]}


@pytest.mark.parametrize("dt", [np.float32, np.float64, np.int32, np.bool_])
def test_constant_folds_in_numpy_are_xlas_to_the_bit(dt):
    """The folds computed in numpy (``lanes.fold``: arithmetic, comparisons, selects, conversions that cannot
    round differently) equal XLA's results bit for bit, on zeros of both signs, subnormals, the largest
    finite values, infinities and NaN, in this process's precision (float64 constants folded as float32
    without x64, as jnp.asarray makes them)."""
    import itertools

    vals = [np.asarray(v, dt)[()] for v in _FOLD_VALUES[dt]]
    lax = jax.lax
    binary = [lax.add_p, lax.sub_p, lax.mul_p, lax.eq_p, lax.ne_p, lax.lt_p, lax.le_p, lax.gt_p, lax.ge_p]
    checked = 0
    for a, b in itertools.product(vals, vals):
        for prim in binary if dt != np.bool_ else [lax.eq_p, lax.ne_p]:
            ca = np.asarray(a).astype(jax.dtypes.canonicalize_dtype(np.asarray(a).dtype))
            out_dt = np.bool_ if prim.name in ("eq", "ne", "lt", "le", "gt", "ge") else ca.dtype
            with jax.ensure_compile_time_eval():
                ref = np.asarray(prim.bind(jnp.asarray(a), jnp.asarray(b))).astype(out_dt)
            got = lanes.fold(prim, {}, [a, b], out_dt)
            assert np.asarray(got).dtype == ref.dtype and np.asarray(got).tobytes() == ref.tobytes(), (prim, a, b)
            checked += 1
        for p_ in (np.bool_(False), np.bool_(True)):
            got = lanes.fold(lax.select_n_p, {}, [p_, a, b], np.asarray(a).dtype)
            assert np.asarray(got).tobytes() == np.asarray(b if p_ else a).tobytes()
    for a in vals:
        for to in (np.float32, np.int32, np.bool_) + ((np.float64,) if jax.config.jax_enable_x64 else ()):
            if np.issubdtype(np.asarray(a).dtype, np.floating) and not np.issubdtype(to, np.floating):
                continue  # (folded by XLA: float -> integer conversions are left to it)
            prm = dict(new_dtype=np.dtype(to), weak_type=False, sharding=None)
            with jax.ensure_compile_time_eval():
                ref = np.asarray(lax.convert_element_type_p.bind(jnp.asarray(a), **prm))
            got = lanes.fold(lax.convert_element_type_p, prm, [a], np.dtype(to))
            assert np.asarray(got).tobytes() == ref.tobytes(), (a, to)
        if dt != np.bool_:
            with jax.ensure_compile_time_eval():
                ref = np.asarray(lax.neg_p.bind(jnp.asarray(a)))
            assert np.asarray(lanes.fold(lax.neg_p, {}, [a], ref.dtype)).tobytes() == ref.tobytes()
    assert checked >= len(vals) ** 2 * 2


def _cases(cfg, w, n, push_s=0.3):
    """n cases: the four reset modes in turn, pushes from -150 to +150 N for 0.1 s at ``push_s``."""
    p1 = walker.params_from_config(cfg, xp=np)
    p = batch([p1] * n)
    k = np.arange(n)
    p = p.replace(reset_mode=(k % 4).astype(np.int32), push_force=np.linspace(-150, 150, n),
                  push_start=np.full(n, int(round(push_s / w.dt)), np.int32),
                  push_steps=np.full(n, int(round(0.1 / w.dt)), np.int32))
    return p, init_batch(w, p)


def test_pallas_backend_needs_the_planar_dynamics():
    with pytest.raises(ConfigError, match="sim.backend"):
        config.load_config(None, {"sim.backend": "pallas"})
    cfg = config.load_config(None, dict(FAST, **{"sim.backend": "pallas"}))
    assert walker.make_walker(cfg).backend == "pallas"
    with pytest.raises(ValueError, match="planar"):
        make_fused_chunk(walker.make_walker(config.load_config(None)), 10)


def test_block_size_is_a_power_of_two_from_a_warp():
    assert [block_size(n) for n in (1, 32, 33, 100, 128, 5000)] == [32, 32, 64, 128, 128, 128]
    # with 132 multiprocessors (an H100): halved while the blocks fill fewer than half of them
    assert [block_size(n, units=132) for n in (1, 100, 2048, 4096, 8448, 8449, 16164, 65536)] == \
        [32, 32, 32, 32, 128, 128, 128, 128]
    assert block_size(4224, units=132) == 64 and block_size(4223, units=132) == 64 and block_size(2112, units=132) == 32
    from mjx_walker.engine.kernel import default_block, gpu_units
    if jax.devices()[0].platform == "cpu":
        assert gpu_units() is None and default_block(2048) == 128  # the CPU: no multiprocessors to fill


@pytest.mark.slow
def test_fused_kernel_equals_the_xla_chunk_over_one_second():
    """64 cases (pushes of -150..+150 N at 0.05 s, four reset modes), 1 s of walking in one launch, a
    snapshot after each right heel contact, early acceptance's orbit check in half of them, interpret
    mode: every leaf equal to float64 rounding."""
    cfg = config.load_config(None, FAST)
    w = walker.make_walker(cfg)
    p, s = _cases(cfg, w, 64, push_s=0.05)
    # early acceptance's orbit check on in the second block (at 30 steps after each right heel contact after
    # the push; its distance is computed under lax.cond), against the initial state: every other case
    # within a wide scale, the rest within a narrow one; 5 strides, so none is accepted inside the second
    k = np.arange(64)
    on = k >= 32
    q0 = np.broadcast_to(np.asarray(s.qpos)[:, None, :], p.orbit_q.shape)
    v0 = np.broadcast_to(np.asarray(s.qvel)[:, None, :], p.orbit_v.shape)
    scale = np.where((k % 2 == 0)[:, None], 1e3, 1e-3) * np.ones((64, 3))
    p = p.replace(orbit_q=q0.copy(), orbit_v=v0.copy(), orbit_scale=scale, orbit_strides=np.where(on, 5, 0).astype(np.int32),
                  orbit_lag=np.full(64, 30, np.int32))
    steps = int(round(1.0 / w.dt))
    ref = jax.jit(make_chunk(w, steps, lags=(0,)))(p, s, (s,))
    got = jax.jit(make_fused_chunk(w, steps, lags=(0,), block=32))(p, s, (s,))
    assert_trees_equal(ref, got, atol=1e-8)
    # the check ran: wide-scale cases counted a stride on the orbit, narrow-scale and check-off cases none
    orb = np.asarray(got[0].on_orbit)
    assert (orb[on & (k % 2 == 0)] > 0).sum() >= 8 and (orb[on & (k % 2 == 1)] == 0).all() and (orb[~on] == 0).all()
    # both paths were taken: cases that walked the whole second, and pushed cases that fell inside it
    out, end = np.asarray(ref[0].outcome), np.asarray(ref[0].step)
    assert (end[out == 0] == steps).all() and (out == 1).sum() >= 4 and (out == 0).sum() >= 32


@pytest.mark.slow
def test_fused_kernel_records_and_stops_blocks_whose_cases_ended():
    """With a recorder (in-kernel samples) and cases that end early (stop steps inside the chunk; the
    first block ends entirely): the same records and states as the XLA chunk."""
    # per-loop proprioceptive delays (hip 4, knee 3, ankle 2 steps): each muscle's column read at its own slot;
    # the trunk-pitch term rides the hip loop's delay
    cfg = config.load_config(None, dict(FAST, **{"delays.buffer_ms": 4, "delays.proprioceptive_ms": 2,
                                                 "delays.hip_loop_ms": 2, "delays.knee_loop_ms": 1,
                                                 "trunk.feedback": True, "trunk.kp": 2.0, "trunk.kd": 0.2,
                                                 "ground.mu_static": 0.9, "ground.mu_sliding": 0.8}))
    assert len(set(walker.params_from_config(cfg, xp=np).delay_prop.tolist())) == 3
    w = walker.make_walker(cfg)
    p, s = _cases(cfg, w, 40, push_s=0.05)
    p = p.replace(stop_step=np.where(np.arange(40) < 32, 30 + np.arange(40), 10 ** 6).astype(np.int32))
    rec = Recorder(10, lean_sample)
    ref = jax.jit(make_chunk(w, 200, rec))(p, s, None)
    got = jax.jit(make_fused_chunk(w, 200, rec, block=32))(p, s, None)
    assert_trees_equal(ref, got, atol=1e-9)
    assert np.asarray(got[0].step)[:32].max() < 70 and np.asarray(got[0].step)[32:].min() == 200


@pytest.mark.slow
def test_fused_rollout_keeps_one_bucket_and_reorders_it_in_place(tmp_path, monkeypatch):
    """With the fused backend, a compacting rollout runs one program: its batch keeps its size, the cases
    still running are put first when they are spread over twice the blocks they need, and the results
    equal the XLA backend's compacting rollout (cases are independent, so order changes nothing)."""
    from mjx_walker import engine

    cfg = config.load_config(None, FAST)
    fused = walker.make_walker(config.load_config(None, dict(FAST, **{"sim.backend": "pallas"})))
    w = walker.make_walker(cfg)
    n = 260  # three blocks of 128
    p, s = _cases(cfg, w, n)
    # every case but every 20th ends at its own step in 55..94: the running ones are spread over all
    # three blocks, and the ended ones differ, so a case put in another's place would show
    k = np.arange(n)
    p = p.replace(stop_step=np.where(k % 20 == 0, 400, 55 + k % 40).astype(np.int32))
    kw = dict(chunk_steps=50, compact=True, min_bucket=8)
    ref = engine.rollout(w, p, s, 400, **kw)
    got = engine.rollout(fused, p, s, 400, **kw)  # each chunk queued ahead: the reorder applies to the next one
    waited = engine.rollout(fused, p, s, 400, queue_ahead=False, **kw)  # the reorder applies to the chunk it saw
    assert len(set(ref.info["batch_sizes"])) > 1 and set(got.info["batch_sizes"]) == {n}
    assert got.info["compactions"] == waited.info["compactions"] == 1
    assert got.info["queued_ahead"] == 7 and waited.info["queued_ahead"] == 0
    assert_trees_equal(ref.state, got.state, atol=1e-8)
    assert_trees_equal(waited.state, got.state, atol=0)  # a case's lane changes nothing of its results

    # checkpointed after every chunk (the one after chunk 2 while chunk 3, queued behind it, is reordered already),
    # interrupted after chunk 3; resumed from chunks 2 and 3: the same batch
    import shutil

    from mjx_walker.engine import loop

    ck, saved, real_save = tmp_path / "ck.npz", {}, loop.ckpt_mod.save

    def keep(path, fingerprint, s_, snap, cur_idx, n_valid, k):
        real_save(path, fingerprint, s_, snap, cur_idx, n_valid, k)
        saved[k] = tmp_path / f"ck-{k}.npz"
        shutil.copy(path, saved[k])

    monkeypatch.setattr(loop.ckpt_mod, "save", keep)
    with pytest.raises(RolloutInterrupted, match="after chunk 3 of 8"):
        engine.rollout(fused, p, s, 400, checkpoint=ck, checkpoint_s=0.0, interrupt_after_chunks=3, **kw)
    assert sorted(saved) == [1, 2, 3]
    for k_ in (2, 3):
        shutil.copy(saved[k_], ck)
        resumed = engine.rollout(fused, p, s, 400, checkpoint=ck, resume=True, **kw)
        assert resumed.info["resumed_at_chunk"] == k_
        assert_trees_equal(got.state, resumed.state, atol=0)

    # an interrupt in the iteration that reordered the queued chunk (here: in its timed save after chunk 2): the
    # interrupt saves chunk 2 in the order it was in, and the resumed run gives the same batch
    calls = []

    def interrupted(path, fingerprint, s_, snap, cur_idx, n_valid, k):
        calls.append(k)
        if len(calls) == 2:  # the timed save after chunk 2 (the first is chunk 1's)
            raise KeyboardInterrupt
        real_save(path, fingerprint, s_, snap, cur_idx, n_valid, k)

    monkeypatch.setattr(loop.ckpt_mod, "save", interrupted)
    ck.unlink()
    with pytest.raises(RolloutInterrupted, match="after chunk 2 of 8"):
        engine.rollout(fused, p, s, 400, checkpoint=ck, checkpoint_s=0.0, **kw)
    assert calls == [1, 2, 2]
    monkeypatch.setattr(loop.ckpt_mod, "save", real_save)
    resumed = engine.rollout(fused, p, s, 400, checkpoint=ck, resume=True, **kw)
    assert resumed.info["resumed_at_chunk"] == 2
    assert_trees_equal(got.state, resumed.state, atol=0)


@pytest.mark.slow
def test_fused_rollout_queues_each_chunk_ahead_with_the_same_results():
    """A fused rollout with a recorder and no compaction launches each chunk before waiting for the one before
    it; its states, records and chunks equal those of the same rollout waiting for each chunk, and the XLA
    backend's. Every case ends inside the fourth of eight chunks, so the fifth, queued already, is dropped."""
    from mjx_walker import engine

    cfg = config.load_config(None, FAST)
    fused = walker.make_walker(config.load_config(None, dict(FAST, **{"sim.backend": "pallas"})))
    w = walker.make_walker(cfg)
    n = 40
    p, s = _cases(cfg, w, n, push_s=0.05)
    p = p.replace(stop_step=(60 + 3 * np.arange(n)).astype(np.int32))  # the last ends at step 177
    kw = dict(chunk_steps=50, recorder=Recorder(10, lean_sample, cases=(0, 5, n - 1)))
    ref = engine.rollout(w, p, s, 400, **kw)
    ahead = engine.rollout(fused, p, s, 400, **kw)
    waited = engine.rollout(fused, p, s, 400, queue_ahead=False, **kw)
    assert ref.info["chunks"] == ahead.info["chunks"] == waited.info["chunks"] == 4
    assert (ahead.info["queued_ahead"], ahead.info["dropped"]) == (4, 1)
    assert (waited.info["queued_ahead"], waited.info["dropped"]) == (0, 0)
    assert_trees_equal(waited.state, ahead.state, atol=0)
    assert_trees_equal(waited.records, ahead.records, atol=0)
    assert_trees_equal(ref.state, ahead.state, atol=1e-8)
    assert_trees_equal(ref.records, ahead.records, atol=1e-8)
    assert np.asarray(ahead.records["step"]).shape == (3, 20)
    with pytest.raises(ValueError, match="queue_ahead"):  # the XLA backend's compaction needs the chunk before
        engine.rollout(w, p, s, 400, chunk_steps=50, compact=True, queue_ahead=True)


_LOWER = r"""
import json, re, sys
import jax, numpy as np
from jax import export
import jax._src.pallas.triton.pallas_call_registration as registration
asm = []
lower = registration.lowering.lower_jaxpr_to_triton_module
def keep(*a, **k):  # the Triton module's text, as Pallas hands it to XLA
    r = lower(*a, **k)
    asm.append(r.module.operation.get_asm(enable_debug_info=False))
    return r
registration.lowering.lower_jaxpr_to_triton_module = keep
from mjx_walker.config import walker_config as config
from mjx_walker.engine.chunk import Recorder, lean_sample
from mjx_walker.engine.kernel import make_fused_chunk
from mjx_walker.engine.loop import batch, init_batch
from mjx_walker.model import walker
cfg = config.load_config(None, json.loads(sys.argv[1]))
w = walker.make_walker(cfg)
p = batch([walker.params_from_config(cfg, xp=np)] * 200)
s = init_batch(w, p)
chunk = make_fused_chunk(w, 100, Recorder(10, lean_sample), lags=(0,), interpret=False)
leaves, tree = jax.tree_util.tree_flatten((p, s, (s,)))
flat = jax.jit(lambda *xs: jax.tree_util.tree_leaves(chunk(*jax.tree_util.tree_unflatten(tree, xs))))
ex = export.export(flat, platforms=("cuda",),
                   disabled_checks=[export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")])(*leaves)
# as the program store keeps it: serialized, read back
txt = export.deserialize(bytearray(ex.serialize())).mlir_module()
print(json.dumps({"dtype": str(s.qpos.dtype), "calls": re.findall(r"custom_call @([\w$.]+)", txt),
                  "warps": re.findall(r"num_warps = (\d+)", txt), "grid": re.findall(r"grid_x = (\d+)", txt),
                  "loop": "scf" in txt and "while" in txt, "modules": len(asm),
                  "loads": sum(m.count("tt.load ") for m in asm), "stores": sum(m.count("tt.store ") for m in asm),
                  "libdevice_sin": sum(m.count("__nv_sinf") for m in asm)}))
"""


def test_fused_kernel_lowers_to_one_triton_kernel_for_cuda():
    """Without a GPU: the chunk (friction, delays, a recorder; float32, as on a GPU) lowers for CUDA to one
    Pallas Triton kernel (two programs of 128 cases for 200 cases) holding the step loop, and no other
    custom call (the rest is the packing of states, XLA's), also after a round trip through the serialized
    form the program store keeps (``engine.program_store``). What remains unchecked here is Triton's
    compile to PTX on the device."""
    import json
    import os
    import subprocess
    import sys
    over = dict(FAST, **{"ground.mu_static": 0.9, "ground.mu_sliding": 0.8, "delays.buffer_ms": 4,
                         "delays.proprioceptive_ms": 4})
    env = dict(os.environ, JAX_ENABLE_X64="0", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", _LOWER, json.dumps(over)], capture_output=True, text=True,
                         env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["dtype"] == "float32"
    assert r["calls"] == ["__gpu$xla.gpu.triton"] and r["grid"] == ["2"] and r["warps"] == ["4"]
    assert r["loop"]
    # one load of the one packed block (parameters and state, floats and integers; Pallas's store of a block
    # reads it first, a load Triton drops) and one store per output block (the state, the records): with a
    # load or store per row, Triton's coalescing pass took minutes (more than 440 s on an H100 host), and
    # its time grows with every load and store
    assert r["modules"] == 1 and r["loads"] == 1 + r["stores"] and r["stores"] == 2
    assert r["libdevice_sin"] == 0  # float32 sines as the branch-free polynomial


def test_poly_sin_cos_tanh_are_float32_accurate_and_keep_non_finite():
    """The kernel's branch-free float32 sin / cos / tanh (``lanes.POLY``) against float64 numpy: error
    below 3e-7 over |x| < 1e3 (XLA's float32 functions: about 7e-8), NaN and +-inf as the library's."""
    x = np.linspace(-1000.0, 1000.0, 400_001).astype(np.float32)
    xd = x.astype(np.float64)
    for name, ref in (("sin", np.sin), ("cos", np.cos)):
        y = np.asarray(lanes.POLY[name](jnp.asarray(x)))
        assert y.dtype == np.float32
        assert np.abs(y - ref(xd)).max() < 3e-7, name
    t = np.linspace(-30.0, 30.0, 120_001).astype(np.float32)
    assert np.abs(np.asarray(lanes.POLY["tanh"](jnp.asarray(t))) - np.tanh(t.astype(np.float64))).max() < 3e-7
    odd = jnp.asarray(np.array([np.nan, np.inf, -np.inf, 0.0], np.float32))
    np.testing.assert_array_equal(np.asarray(lanes.POLY["tanh"](odd)), [np.nan, 1.0, -1.0, 0.0])
    for name in ("sin", "cos"):
        assert np.isnan(np.asarray(lanes.POLY[name](odd))[:3]).all()


def test_lanes_use_the_polynomials_only_when_asked_and_only_in_float32():
    def f(x):
        return jnp.sin(x) + jnp.cos(x) * jnp.tanh(x)

    for dtype in (np.float32, np.float64):
        x = jnp.asarray(np.linspace(-3, 3, 64), dtype)
        closed, _ = lanes.trace(f, jax.ShapeDtypeStruct((), dtype))
        exact = lanes.run(closed, [lanes.from_batch(x)], 64)[0][()]
        poly = lanes.run(closed, [lanes.from_batch(x)], 64, poly_math=True)[0][()]
        np.testing.assert_array_equal(np.asarray(exact), np.asarray(f(x)))
        if dtype == np.float64:
            np.testing.assert_array_equal(np.asarray(poly), np.asarray(exact))
        else:
            d = np.abs(np.asarray(poly) - np.asarray(exact))
            assert 0 < d.max() < 1e-6


@pytest.mark.parametrize("rows", [1, 2, 16, 256])
def test_kernel_rows_split_and_join_back_in_order(rows):
    from mjx_walker.engine.kernel import _join_rows, _split_rows
    x = jnp.asarray(np.random.default_rng(rows).normal(size=(rows, 32)), jnp.float32)
    parts = _split_rows(x)
    assert len(parts) == rows and all(p.shape == (32,) for p in parts)
    for i, p in enumerate(parts):
        np.testing.assert_array_equal(np.asarray(p), np.asarray(x[i]))
    np.testing.assert_array_equal(np.asarray(_join_rows(parts)), np.asarray(x))


@pytest.mark.slow
def test_fused_kernel_equals_the_xla_chunk_with_a_feedforward():
    """The pattern and the blend inside the fused kernel (interpret mode): 32 cases, shares 0.2..1, 40 steps."""
    rng = np.random.default_rng(0)
    pattern = {f"feedforward.{m}": [0.2] + [float(x) for x in 0.1 * rng.standard_normal(4)] for m in config.MUSCLES}
    cfg = config.load_config(None, dict(FAST, **pattern, **{"feedforward.harmonics": 2, "feedforward.share": 0.5}))
    w = walker.make_walker(cfg)
    p1 = walker.params_from_config(cfg, xp=np)
    p = batch([p1] * 32)
    p = p.replace(ff_share=np.linspace(0.2, 1.0, 32), reset_mode=(np.arange(32) % 4).astype(np.int32))
    s = init_batch(w, p)
    ref = jax.jit(make_chunk(w, 40))(p, s, None)
    got = jax.jit(make_fused_chunk(w, 40, block=32))(p, s, None)
    for x, y in zip(jax.tree_util.tree_leaves(ref[0]), jax.tree_util.tree_leaves(got[0])):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=1e-8)
    # the share reached the muscles: different shares, different activations
    act = np.asarray(ref[0].act)
    assert np.abs(act[0] - act[-1]).max() > 1e-3


def test_uniform_leaves_are_the_parameters_every_case_shares():
    """``kernel.uniform_leaves``: a leaf is offered as a constant only if every case holds the same value
    (NaN equal to NaN), with one case's value; a leaf that differs in one case stays data."""
    from mjx_walker.engine.kernel import uniform_leaves

    cfg = config.load_config(None, FAST)
    p1 = walker.params_from_config(cfg, xp=np)
    p = batch([p1] * 5)
    names = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(p)[0]]
    assert len(uniform_leaves(p)) == len(names)
    f = p.push_force.copy()
    f[3] = 10.0
    arms = p.arms.copy()
    arms[:, 0, 0] = np.nan
    u = uniform_leaves(p.replace(push_force=f, arms=arms))
    assert names.index(".push_force") not in u and names.index(".arms") in u
    assert np.isnan(u[names.index(".arms")][0, 0]) and u[names.index(".arms")].shape == p.arms.shape[1:]


@pytest.mark.slow
def test_fused_kernel_with_the_shared_parameters_as_constants_equals_the_xla_chunk():
    """The leaves every case shares compiled into the kernel as constants (``constants``), the pushes and
    reset modes still data: 32 cases over 0.3 s equal to the XLA chunk to float64 rounding."""
    from mjx_walker.engine.kernel import uniform_leaves

    cfg = config.load_config(None, FAST)
    w = walker.make_walker(cfg)
    p, s = _cases(cfg, w, 32, push_s=0.05)
    consts = uniform_leaves(p)
    names = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(p)[0]]
    assert names.index(".push_force") not in consts and names.index(".reset_mode") not in consts
    assert names.index(".f_max") in consts and len(consts) > len(names) - 6
    steps = 300
    ref = jax.jit(make_chunk(w, steps))(p, s, None)
    got = jax.jit(make_fused_chunk(w, steps, block=32, constants=consts))(p, s, None)
    assert_trees_equal(ref, got, atol=1e-8)
    assert np.ptp(np.asarray(ref[0].qvel)[:, 0]) > 0.1  # the pushes (data, not constants) moved the cases apart



def test_programs_compile_the_walkers_own_parameters_in_and_refuse_a_batch_without_them():
    """The fused backend's programs take the walker's own parameters (not the per-case ones: pushes, modes,
    stop steps) as the kernel's constants from the first batch, and refuse a later batch whose value of
    one differs (it would get another walker's results); per-case leaves may differ. XLA: no constants."""
    from mjx_walker import engine

    cfg = config.load_config(None, dict(FAST, **{"sim.backend": "pallas"}))
    w = walker.make_walker(cfg)
    p = batch([walker.params_from_config(cfg, xp=np)] * 4)
    names = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(p)[0]]
    progs = engine.Programs(w, 10, store=None)
    progs.fix_constants(p)
    assert names.index(".f_max") in progs.constants and names.index(".push_force") not in progs.constants
    assert names.index(".stop_step") not in progs.constants and names.index(".reset_mode") not in progs.constants
    progs.fix_constants(p.replace(push_force=np.linspace(-50.0, 50.0, 4), reset_mode=np.arange(4, dtype=np.int32)))
    with pytest.raises(ValueError, match=r"parameters\.f_max: these programs compiled it in as a constant"):
        progs.fix_constants(p.replace(f_max=p.f_max * 1.01))
    wx = walker.make_walker(config.load_config(None, FAST))
    xla = engine.Programs(wx, 10, store=None)
    xla.fix_constants(p)
    assert xla.constants == {}
