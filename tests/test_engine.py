"""The batched engine: chunking, early stop, compaction, checkpoints and resume, sharding, CPU safety."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_walker.config import walker_config as config
from mjx_walker import engine
from mjx_walker.engine.programs import ahead_args
from mjx_walker.model import walker
from mjx_walker.config.walker_config import ConfigError
from mjx_walker.model.state import Outcome
from mjx_walker.model.step import step

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def default_cfg():
    return config.load_config(REPO / "configs" / "default.toml")


@pytest.fixture(scope="module")
def dw(default_cfg):
    return walker.make_walker(default_cfg)


def _pushed_batch(cfg, forces, onset_s=0.2, stop_s=1.5):
    """Cases of the default walker pushed at ``onset_s`` with each force (some fall fast, some walk)."""
    dt = cfg.sim.dt_s
    base = walker.params_from_config(cfg, stop_s=stop_s, xp=np)
    plist = [base.replace(push_force=np.asarray(f, base.push_force.dtype), push_start=np.int32(round(onset_s / dt)),
                          push_steps=np.int32(round(0.1 / dt))) for f in forces]
    return engine.batch(plist)


FORCES = [0.0, -3000.0, 40.0, 3000.0, -60.0, -2500.0, 2500.0, 10.0, -4000.0]


def test_a_batch_of_configs_has_each_configs_own_parameters(default_cfg):
    """``walker.params_from_configs`` (a calibration's candidates, one leaf at a time) equals the stacked
    ``params_from_config`` of each case: unlike muscles, delays, ground, start, reset modes and stop times, each
    case in its own row, the leaves' dtypes as one case's."""
    import jax.tree_util as tu

    cfgs = [default_cfg,
            config.load_config(REPO / "configs" / "default.toml", {"muscles.SO.f_max_N": 5000.0, "delays.motor_ms": 5.0, "delays.buffer_ms": 20.0,
                                                                   "ground.mu": 0.6, "init.phase_cycle": 0.3}),
            config.load_config(REPO / "configs" / "default.toml", {"reference.offset_hip_rad": 0.05,
                                                                   "ground.heel_x_m": -0.05, "delays.contact_ms": 7.0,
                                                                   "delays.buffer_ms": 20.0})]
    modes, starts, stops = ["none", "both", "contact"], [0.0, 1.0, 2.5], [None, 3.0, 4.0]
    many = walker.params_from_configs(cfgs, modes, starts, stops)
    one = engine.batch([walker.params_from_config(c, reset=m, reset_start_s=a, stop_s=b, xp=np)
                        for c, m, a, b in zip(cfgs, modes, starts, stops)])
    for (path, a), b in zip(tu.tree_leaves_with_path(many), tu.tree_leaves(one)):
        assert isinstance(a, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, tu.keystr(path)
        np.testing.assert_array_equal(a, b, err_msg=tu.keystr(path))
    assert len({float(x) for x in many.f_max[:, 5]}) == 2 and len(set(many.reset_mode.tolist())) == 3
    with pytest.raises(ValueError):
        walker.params_from_configs(cfgs, modes[:2], starts, stops)  # one of each per case


def test_chunking_divides_the_run():
    assert engine.chunking(20000, 2000, 10) == (2000, 10)
    cs, n = engine.chunking(3000, 2000, 10)
    assert cs * n == 3000 and cs % 10 == 0
    with pytest.raises(ValueError):
        engine.chunking(3005, 2000, 10)


def test_rollout_equals_a_plain_step_loop(dw, default_cfg):
    """The engine (chunks, vmap, records) computes exactly what a plain loop of ``step`` does."""
    p = _pushed_batch(default_cfg, [0.0, -3000.0])
    s = engine.init_batch(dw, p)
    n = 600
    res = engine.rollout(dw, p, s, n, chunk_steps=200, recorder=engine.Recorder(100, engine.lean_sample),
                         stop_when_done=False)
    loop = jax.jit(lambda pi, s: jax.lax.fori_loop(0, n, lambda k, s: step(dw, pi, s), s))  # one program for both
    for i in range(2):
        pi = jax.tree_util.tree_map(lambda x: x[i], p)
        si = jax.tree_util.tree_map(lambda x: x[i], s)
        ref = loop(pi, si)
        np.testing.assert_allclose(res.state.qpos[i], np.asarray(ref.qpos), rtol=0, atol=1e-12)
        assert res.records["qpos"].shape == (2, 6, 9)
        np.testing.assert_allclose(res.records["qpos"][i, -1], np.asarray(ref.qpos), atol=1e-12)
    assert res.info["steps_computed"] == 2 * 600


@pytest.mark.slow
def test_compaction_changes_nothing_but_the_work(dw, default_cfg):
    """Gathering the running cases into smaller batches gives the same outcomes and states (float64),
    with fewer case-steps computed, and ended cases frozen at their outcome."""
    p = _pushed_batch(default_cfg, FORCES)
    s = engine.init_batch(dw, p)
    steps = 3000
    full = engine.rollout(dw, p, s, steps, chunk_steps=200, compact=False)
    comp = engine.rollout(dw, p, s, steps, chunk_steps=200, compact=True, min_bucket=2)
    np.testing.assert_array_equal(comp.state.outcome, full.state.outcome)
    np.testing.assert_array_equal(comp.state.outcome_step, full.state.outcome_step)
    np.testing.assert_allclose(comp.state.qpos, full.state.qpos, rtol=0, atol=1e-9)
    oc = full.state.outcome
    assert (oc == Outcome.FELL).sum() >= 4 and (oc == Outcome.WALKING).sum() >= 3  # a real mix
    assert comp.info["steps_computed"] < full.info["steps_computed"]
    assert min(comp.info["batch_sizes"]) < len(FORCES)
    # the survivors ran to their stop step (1.5 s), the fallen ones stopped at their fall
    walking = oc == Outcome.WALKING
    assert np.all(comp.state.step[walking] == 3000)
    assert np.all(comp.state.step[~walking] == comp.state.outcome_step[~walking])


@pytest.mark.slow
def test_programs_compiled_ahead_are_the_ones_used(dw, default_cfg):
    """``precompile=True`` compiles every bucket at the start, in threads: the rollout then compiles
    nothing on demand (no signature it did not foresee) and its arrays equal the serial run's bit for bit."""
    p = _pushed_batch(default_cfg, FORCES)
    s = engine.init_batch(dw, p)
    kw = dict(chunk_steps=200, compact=True, min_bucket=2)
    ref = engine.rollout(dw, p, s, 3000, **kw)
    res = engine.rollout(dw, p, s, 3000, precompile=True, **kw)
    assert len(set(ref.info["batch_sizes"])) >= 2  # compaction reached a smaller bucket
    assert res.info["precompile_misses"] == 0
    assert res.info["batch_sizes"] == ref.info["batch_sizes"]
    for a, b in zip(jax.tree_util.tree_leaves(res.state), jax.tree_util.tree_leaves(ref.state)):
        np.testing.assert_array_equal(a, b)
    # programs handed in must be of the rollout's setup; ones started earlier are used, not recompiled
    progs = engine.Programs(dw, 200)
    with pytest.raises(ValueError, match="unroll"):
        engine.rollout(dw, p, s, 3000, programs=progs, unroll=2, **kw)
    sizes = sorted(set(ref.info["batch_sizes"]), reverse=True)
    devs = engine.Devices()
    args = [(engine.abstract(p, n, devs), engine.abstract(s, n, devs), None) for n in sizes]
    progs.ahead(args, background=True)  # lowered on the lowering thread, as the sweep does
    again = engine.rollout(dw, p, s, 3000, programs=progs, **kw)
    assert again.info["precompile_misses"] == 0 and progs.misses == 0
    np.testing.assert_array_equal(again.state.qpos, ref.state.qpos)
    # a program lowered in the background is the one the calling thread lowers (same persistent-cache key)
    assert progs.get(args[-1])[1].as_text() == progs._lower(args[-1]).as_text()
    with pytest.raises(ValueError, match="another walker"):
        engine.rollout(walker.make_walker(default_cfg), p, s, 3000, programs=progs, **kw)
    progs.close()
    # the program each size runs: a CPU size above the LAPACK-safe block is compiled whole (the rollout
    # compiles it to look for LAPACK); with max_block, sizes above it run, and are compiled, as blocks
    lead = lambda args: [int(a[1].step.shape[0]) for a in args]
    big = [1000, 500, 250]
    assert lead(ahead_args(p, s, None, big, devs, None)) == big
    assert lead(ahead_args(p, s, None, big, devs, 256)) == [256, 250]


def test_fused_bucket_is_reordered_only_where_running_cases_touch_twice_the_blocks_they_need():
    """The fused backend's in-place reorder rule (blocks of 128 cases for 384): two running cases in two
    blocks need one, so reorder; in one block, no; 129 running cases spread over three blocks need two,
    and 2 x 2 > 3, so no; nothing running: nothing to reorder for."""
    from mjx_walker.engine.loop import _scattered

    ended = np.ones(384, bool)
    ended[[0, 200]] = False
    assert _scattered(ended, 2)
    ended = np.ones(384, bool)
    ended[[0, 5]] = False
    assert not _scattered(ended, 2)
    ended = np.ones(384, bool)
    ended[::2][:129] = False  # cases 0, 2, ..., 256: blocks 0, 1 and 2
    assert (~ended).sum() == 129 and not _scattered(ended, 129)
    assert not _scattered(np.ones(384, bool), 0)


def test_chunk_states_and_phases_are_one_per_chunk_run(dw, default_cfg):
    """``chunk_states=True`` keeps each chunk's end state, equal to a rollout stopped there; the timing of
    each chunk (``chunk_phases``) is kept for every chunk run, the last one before an early stop too."""
    p = _pushed_batch(default_cfg, [0.0, 40.0], stop_s=0.25)
    s = engine.init_batch(dw, p)
    res = engine.rollout(dw, p, s, 2000, chunk_steps=100, chunk_states=True)  # both stop at 0.25 s
    n = int(np.ceil(round(0.25 / dw.dt) / 100))
    assert res.info["chunks"] == n == len(res.chunk_states) == len(res.info["chunk_phases"]) < 20
    assert all(len(ph) == 4 and min(ph) >= 0 for ph in res.info["chunk_phases"])
    two = engine.rollout(dw, p, s, 200, chunk_steps=100, stop_when_done=False)
    for a, b in zip(jax.tree_util.tree_leaves(res.chunk_states[1]), jax.tree_util.tree_leaves(two.state)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="neither compacted nor checkpointed"):
        engine.rollout(dw, p, s, 200, chunk_steps=100, chunk_states=True, compact=True)


def test_initial_states_through_the_program_store_are_the_traced_ones(dw, default_cfg, tmp_path):
    """The initial states' program kept in the program store gives the states of the program traced in this
    process, bit for bit, when written and when read back by a later run (no trace)."""
    from mjx_walker.engine import loop

    p = _pushed_batch(default_cfg, [0.0, 40.0], stop_s=0.3)
    plain = engine.init_batch(dw, p, store_root=None)
    clear = lambda: (loop._stored_init.cache_clear(), loop._stored_init_lowered.cache_clear())
    clear()
    shapes = engine.init_shapes(dw, p, store_root=tmp_path)  # lowered (and written), not computed
    assert len(list(tmp_path.glob("*.jaxexport"))) == 1
    made = engine.init_batch(dw, p, store_root=tmp_path)
    clear()  # a later run: read from the file
    again = engine.init_batch(dw, p, store_root=tmp_path)
    assert len(list(tmp_path.glob("*.jaxexport"))) == 1
    for got in (made, again):
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(plain)
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(plain)):
            np.testing.assert_array_equal(a, b)
    # the states' shapes before they exist: through the store (its lowering) and without one (a trace)
    for sh in (shapes, engine.init_shapes(dw, p, store_root=None)):
        assert jax.tree_util.tree_structure(sh) == jax.tree_util.tree_structure(plain)
        assert [(a.shape, a.dtype) for a in jax.tree_util.tree_leaves(sh)] == \
            [(np.shape(b), np.asarray(b).dtype) for b in jax.tree_util.tree_leaves(plain)]


def test_stored_programs_are_read_back_and_compute_the_same(dw, default_cfg, tmp_path):
    """A program exported to the store by one run is read back by the next (no tracing, no lowering of the
    chunk) and computes the same arrays, records and snapshots included, as the program lowered plainly;
    a changed setup or walker is another key, a damaged file is made again."""
    from mjx_walker.engine import program_store
    from mjx_walker.engine.chunk import Recorder, lean_sample

    p = _pushed_batch(default_cfg, [0.0, -3000.0, 40.0], stop_s=0.3)
    s = engine.init_batch(dw, p)
    rec = Recorder(10, lean_sample)
    setup = (100, rec, (0, 5))
    run = lambda progs: engine.rollout(dw, p, s, 300, chunk_steps=100, recorder=rec, snapshot=(0, 5),
                                       programs=progs)
    plain = run(engine.Programs(dw, *setup, store=None))
    first, second = program_store.Store(tmp_path), program_store.Store(tmp_path)
    made = run(engine.Programs(dw, *setup, store=first))
    again = run(engine.Programs(dw, *setup, store=second))
    assert (first.saved, first.loaded, second.saved, second.loaded) == (1, 0, 0, 1)
    assert len(list(tmp_path.glob("*" + program_store.SUFFIX))) == 1
    for res in (made, again):
        got, ref = (res.state, res.snapshot, res.records), (plain.state, plain.snapshot, plain.records)
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(ref) and plain.records
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref)):
            np.testing.assert_array_equal(a, b)
    # read back, the chunk is not traced at all
    progs = engine.Programs(dw, *setup, store=program_store.Store(tmp_path))
    progs.chunk = progs.jitted = None
    np.testing.assert_array_equal(run(progs).state.qpos, plain.state.qpos)
    assert progs.store.loaded == 1
    # a recorder that is not the package's own function is not stored (the key could not follow its code)
    mine = Recorder(10, lambda w, q, x: {"qpos": x.qpos})
    fourth = program_store.Store(tmp_path)
    engine.rollout(dw, p, s, 100, chunk_steps=100, recorder=mine, programs=engine.Programs(dw, 100, mine, store=fourth))
    assert (fourth.saved, fourth.loaded) == (0, 0)
    # what the key depends on: the chunk setup, the walker's compiled sections, the arguments' shapes
    sig = lambda n: engine.programs._signature(tuple(engine.abstract(t, n, engine.Devices()) for t in (p, s)))
    key = first.key(dw, (100, rec, (0, 5), 1), sig(3))
    assert key == second.key(dw, (100, rec, (0, 5), 1), sig(3))
    other = walker.make_walker(config.load_config(REPO / "configs" / "default.toml", {"joints.viscosity_knee_Nms": 3.0}))
    assert len({key, first.key(dw, (200, rec, (0, 5), 1), sig(3)), first.key(dw, (100, None, (0, 5), 1), sig(3)),
                first.key(dw, (100, rec, (0, 5), 1), sig(4)), first.key(other, (100, rec, (0, 5), 1), sig(3))}) == 5
    for f in tmp_path.glob("*" + program_store.SUFFIX):
        f.write_bytes(b"not a program")
    third = program_store.Store(tmp_path)
    remade = run(engine.Programs(dw, *setup, store=third))
    assert (third.saved, third.loaded) == (1, 0)
    np.testing.assert_array_equal(remade.state.qpos, plain.state.qpos)


@pytest.mark.slow
def test_interrupted_rollout_resumes_to_the_same_arrays(dw, default_cfg, tmp_path):
    """Interrupt after 2 chunks (checkpoint written), resume: every final array equals an uninterrupted run."""
    p = _pushed_batch(default_cfg, FORCES)
    s = engine.init_batch(dw, p)
    kw = dict(chunk_steps=200, compact=True, min_bucket=2)
    ref = engine.rollout(dw, p, s, 3000, **kw)
    ck = tmp_path / "ck.npz"
    with pytest.raises(engine.RolloutInterrupted, match="--resume"):
        engine.rollout(dw, p, s, 3000, checkpoint=ck, fingerprint="abc", interrupt_after_chunks=2, **kw)
    assert ck.is_file()
    with pytest.raises(ConfigError, match="other inputs"):
        engine.rollout(dw, p, s, 3000, checkpoint=ck, fingerprint="xyz", resume=True, **kw)
    res = engine.rollout(dw, p, s, 3000, checkpoint=ck, fingerprint="abc", resume=True, **kw)
    assert res.info["resumed_at_chunk"] == 2
    for a, b in zip(jax.tree_util.tree_leaves(res.state), jax.tree_util.tree_leaves(ref.state)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_snapshot_is_the_state_after_the_last_right_heel_contact(dw, default_cfg):
    p = _pushed_batch(default_cfg, [0.0])
    s = engine.init_batch(dw, p)
    res = engine.rollout(dw, p, s, 3000, chunk_steps=200, snapshot=True)
    snap = res.snapshot
    assert int(snap.last_hc[0, 0]) == int(snap.step[0]) - 1  # taken one step after the HC was detected
    assert int(snap.step[0]) <= 3000 and bool(snap.in_contact[0, 0])
    assert int(res.state.last_hc[0, 0]) == int(snap.last_hc[0, 0])  # it is the latest one


_LARGE = textwrap.dedent("""
    import sys, json, jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from mjx_walker import config, engine, walker
    cfg = config.load_config(sys.argv[1], {"sim.jacobian": sys.argv[2]})
    w = walker.make_walker(cfg)
    n = int(sys.argv[3])
    p = engine.batch([walker.params_from_config(cfg, xp=np)] * n)
    p = p.replace(init_vx=p.init_vx + np.linspace(-0.05, 0.05, n))
    s = engine.init_batch(w, p)
    res = engine.rollout(w, p, s, 400, chunk_steps=200, stop_when_done=False)
    print("RESULT", json.dumps({"blocks": res.info["blocks"], "steps": int(res.state.step.min()),
                               "x": float(res.state.qpos[:, 0].mean())}))
""")


@pytest.mark.slow
@pytest.mark.parametrize("jacobian, blocks", [("sparse", 1), ("dense", 5)])
def test_cpu_batch_over_1000_cases_finishes(tmp_path, jacobian, blocks):
    """Regression (CPU hang): 1100 cases in one rollout finish. The default (sparse, pure-JAX mass matrix)
    needs no LAPACK and runs as one batch; with LAPACK in the program (dense) the engine runs blocks of
    256 cases, since jaxlib 0.10's batched LAPACK kernels deadlock a 2-thread pool on batches this size."""
    script = tmp_path / "large.py"
    script.write_text(_LARGE)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, str(script), str(REPO / "configs" / "default.toml"), jacobian, "1100"],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.split("RESULT", 1)[1])
    assert out["blocks"] == blocks and out["steps"] == 400 and out["x"] > 0.2


_SHARDED = textwrap.dedent("""
    import sys, jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from mjx_walker import config, engine, walker
    assert len(jax.local_devices()) == int(sys.argv[2]), jax.local_devices()
    cfg = config.load_config(sys.argv[1])
    w = walker.make_walker(cfg)
    dt = cfg.sim.dt_s
    base = walker.params_from_config(cfg, stop_s=1.0, xp=np)
    forces = [0.0, -3000.0, 40.0, 3000.0, -60.0]  # 5 cases: padded to a multiple of the devices
    p = engine.batch([base.replace(push_force=np.asarray(f), push_start=np.int32(400), push_steps=np.int32(200))
                      for f in forces])
    s = engine.init_batch(w, p)
    res = engine.rollout(w, p, s, 2000, chunk_steps=200, compact=True, min_bucket=2)
    np.savez(sys.argv[3], outcome=res.state.outcome, qpos=res.state.qpos, step=res.state.step,
             devices=len(res.info["devices"]))
""")


@pytest.mark.slow
def test_two_forced_cpu_devices_equal_one(tmp_path):
    """The case axis sharded over 2 (forced) CPU devices gives the outcomes and states of 1 device."""
    script = tmp_path / "sharded.py"
    script.write_text(_SHARDED)
    out = {}
    for n in (1, 2):
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
                   XLA_FLAGS=f"--xla_force_host_platform_device_count={n}")
        r = subprocess.run([sys.executable, str(script), str(REPO / "configs" / "default.toml"), str(n),
                            str(tmp_path / f"d{n}.npz")], env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-3000:]
        out[n] = np.load(tmp_path / f"d{n}.npz")
    assert int(out[2]["devices"]) == 2 and int(out[1]["devices"]) == 1
    np.testing.assert_array_equal(out[1]["outcome"], out[2]["outcome"])
    np.testing.assert_array_equal(out[1]["step"], out[2]["step"])
    np.testing.assert_allclose(out[1]["qpos"], out[2]["qpos"], rtol=0, atol=1e-9)
    assert set(out[1]["outcome"].tolist()) >= {Outcome.WALKING, Outcome.FELL}
