"""The step: batching, reset modes, precision, outcome latching, energy, and the MJX pipeline it replaces.

These compile MJX code (several seconds per compiled function on CPU), so every rollout goes through
a few shared jitted functions: a single-case ``init_state`` and a 200-step ``lax.scan`` chunk, called
repeatedly for longer runs. Time step: dt = 0.5 ms (the substitute config), so 2000 steps = 1 s.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_walker.model import push
from mjx_walker.model import walker
from mjx_walker.model._mjx import mjx
from mjx_walker.model.state import Outcome
from mjx_walker.model.step import step

REPO = Path(__file__).resolve().parents[1]
CHUNK = 200
FIELDS = ("qpos", "qvel", "phi", "phi_hat")


def _chunk_fn(w, counter: list | None = None):
    """CHUNK steps under lax.scan; returns the final state and per-step records."""
    def chunk(p, s):
        if counter is not None:
            counter[0] += 1  # runs at trace time only
        def body(s, _):
            s = step(w, p, s)
            rec = dict(qpos=s.qpos, qvel=s.qvel, phi=s.phi, phi_hat=s.phi_hat, in_contact=s.in_contact,
                       outcome=s.outcome, grf=s.grf)
            return s, rec
        return jax.lax.scan(body, s, None, length=CHUNK)
    return chunk


def _f64(x):
    """A strongly typed float64 scalar (a weakly typed one would change the jit signature and retrace)."""
    return jnp.asarray(x, jnp.float64)


def _stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


class Sim:
    """Compiled single-case rollouts of one walker (record k is the state after step k + 1)."""

    def __init__(self, w):
        self.w = w
        self.init = jax.jit(lambda p: walker.init_state(w, p))
        self.chunk = jax.jit(_chunk_fn(w))

    def run(self, p, n_steps, s=None, chunk=None):
        assert n_steps % CHUNK == 0
        s = self.init(p) if s is None else s
        chunk = chunk or self.chunk
        recs = []
        for _ in range(n_steps // CHUNK):
            s, rec = chunk(p, s)
            recs.append(jax.tree_util.tree_map(np.asarray, rec))
        axis = 1 if np.ndim(recs[0]["outcome"]) == 2 else 0  # batched records: (batch, time, ...)
        return s, {k: np.concatenate([r[k] for r in recs], axis=axis) for k in recs[0]}


@pytest.fixture(scope="module")
def sim(w):
    return Sim(w)


def _events(in_contact):
    """Touchdown / liftoff flags per record from the foot-contact record (time, 2); starts in the air."""
    prev = np.concatenate([np.zeros((1, 2), bool), in_contact[:-1]], 0)
    return in_contact & ~prev, ~in_contact & prev


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# --------------------------------------------------------------------------------------------------
# the step against MuJoCo's own pipeline
# --------------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_stages_equal_mjx_forward_pipeline(w, params):
    """Our MJX stages (kinematics, com_pos, crb; com_vel, passive, rne; Euler) give the same next state
    as MJX's fwd_position / fwd_velocity / fwd_acceleration / euler for the same applied force, at a
    mid-stride state and a random force (float64: to round-off)."""
    from mjx_walker.model import step as step_mod

    s = walker.init_state(w, params)
    s = jax.jit(lambda s: jax.lax.fori_loop(0, 400, lambda i, s: step(w, params, s), s))(s)
    qfrc = jnp.asarray(np.random.default_rng(0).normal(0, 50, w.mj_model.nv))
    ours = step_mod._integrate(w, step_mod._position(w, s), qfrc)
    m = w.mjx_model
    d = walker.data_of(w, s.qpos, s.qvel).replace(qfrc_applied=qfrc)
    ref = mjx.euler(m, mjx.fwd_acceleration(m, mjx.fwd_velocity(m, mjx.fwd_position(m, d))))
    np.testing.assert_allclose(np.asarray(ours.qvel), np.asarray(ref.qvel), rtol=1e-10, atol=1e-10, err_msg="qvel")
    np.testing.assert_allclose(np.asarray(ours.qpos), np.asarray(ref.qpos), rtol=1e-12, atol=1e-12, err_msg="qpos")
    assert np.abs(np.asarray(ref.qvel - s.qvel)).max() > 1e-4  # the step did move the state


def test_push_generalized_force_equals_xfrc_applied(w, params):
    """The push as J^T F at the HAT COM equals MuJoCo's own mapping of a force at that point (xfrc_applied)."""
    p = params.replace(push_force=_f64(123.0), push_start=jnp.asarray(0, jnp.int32),
                       push_steps=jnp.asarray(10, jnp.int32))
    s = walker.init_state(w, p)
    m = w.mjx_model
    d = mjx.com_pos(m, mjx.kinematics(m, walker.data_of(w, s.qpos, s.qvel)))
    ours = np.asarray(push.generalized_force(w, p, s, d))
    xfrc = jnp.zeros((w.mj_model.nbody, 6), jnp.float64).at[w.index.hat_body, 0].set(123.0)
    ref = np.asarray(mjx.xfrc_accumulate(m, d.replace(xfrc_applied=xfrc)))
    np.testing.assert_allclose(ours, ref, atol=1e-10)
    assert abs(ours[w.index.root_dof[0]] - 123.0) < 1e-9  # all of it on the forward slide
    # outside its window the push is exactly zero
    late = s.replace(step=jnp.asarray(10, jnp.int32))
    assert np.all(np.asarray(push.generalized_force(w, p, late, d)) == 0)


# --------------------------------------------------------------------------------------------------
# batching
# --------------------------------------------------------------------------------------------------

def test_vmapped_step_equals_single_step(sim, params):
    """A batch of different cases under vmap evolves exactly as each case run alone (float64, 1e-10)."""
    cases = [
        walker.with_reset(params, "none", 0),
        walker.with_reset(params.replace(init_vx=_f64(1.2), kappa=_f64(150.0)), "contact", 0),
        walker.with_reset(params.replace(init_vx=_f64(1.6), init_phase=_f64(0.3)), "both", 60),
    ]
    singles = [sim.run(p, CHUNK)[1] for p in cases]
    batched = jax.jit(jax.vmap(_chunk_fn(sim.w)))
    pb = _stack(cases)
    sb = _stack([sim.init(p) for p in cases])
    _, rb = sim.run(pb, CHUNK, s=sb, chunk=batched)
    for i, single in enumerate(singles):
        for f in FIELDS:
            err = np.abs(rb[f][i] - single[f]).max()
            assert err < 1e-10, f"case {i} field {f}: batched vs single differ by {err:.2e}"
        np.testing.assert_array_equal(rb["in_contact"][i], single["in_contact"])
    # the cases really are different (the batch is not trivially identical)
    assert np.abs(singles[0]["qpos"] - singles[1]["qpos"]).max() > 1e-2
    assert np.abs(singles[0]["phi"] - singles[2]["phi"]).max() > 1e-2
    assert singles[0]["in_contact"].any(), "the walker should land within the 0.1 s window"


def test_reset_mode_is_per_case_data(sim, params):
    """Reset modes none/contact/off/both run in one compiled batch and change the phase dynamics as eq. (6) says."""
    traces = [0]
    batched = jax.jit(jax.vmap(_chunk_fn(sim.w, traces)))
    cases = [walker.with_reset(params, mode, 0) for mode in range(4)]
    pb = _stack(cases)
    sb = _stack([sim.init(p) for p in cases])
    sb, r = sim.run(pb, 3000, s=sb, chunk=batched)  # 1.5 s in 15 calls
    assert traces[0] == 1, f"the batched rollout was traced {traces[0]} times"

    phi, hat, contact = r["phi"], r["phi_hat"], r["in_contact"]
    none, c_mode, o_mode, b_mode = 0, 1, 2, 3
    np.testing.assert_array_equal(hat[none], phi[none])  # 'none': eq. (4) only, phi_hat is phi

    td, lo = _events(contact[none])
    first_td = int(np.argmax(td[:, 0]))
    assert td[:, 0].any() and first_td * sim.w.dt < 0.3, "right foot should land within 0.3 s"
    first_lo = int(np.argmax(lo.any(1)))
    assert lo.any() and first_lo > first_td
    for m in (c_mode, o_mode, b_mode):  # before any event the modes are indistinguishable
        np.testing.assert_allclose(phi[m][:first_td], phi[none][:first_td], atol=1e-12)
    for m in (c_mode, b_mode):  # contact reset: phi_hat jumps to phi_cont, then phi is pulled off 'none'
        assert hat[m][first_td, 0] == float(params.phi_cont)
        dev = np.abs(_wrap(phi[m] - phi[none]))[first_td + 1:first_td + 100].max()
        assert dev > 1e-2, f"mode {m}: phi did not respond to the touchdown reset ({dev:.2e})"
    np.testing.assert_allclose(phi[o_mode][:first_lo], phi[none][:first_lo], atol=1e-12)  # 'off' ignores touchdown
    leg = int(np.argmax(lo[first_lo]))
    assert hat[o_mode][first_lo, leg] == pytest.approx(float(params.phi_off), abs=1e-12)
    assert np.abs(_wrap(phi[o_mode] - phi[none]))[first_lo + 1:].max() > 1e-2
    assert np.abs(_wrap(phi[c_mode] - phi[o_mode])).max() > 0.1
    for m in range(4):  # event counters agree with the recorded contact flags
        td_m, lo_m = _events(contact[m])
        np.testing.assert_array_equal(np.asarray(sb.n_touchdown[m]), td_m.sum(0))
        np.testing.assert_array_equal(np.asarray(sb.n_liftoff[m]), lo_m.sum(0))


# --------------------------------------------------------------------------------------------------
# precision
# --------------------------------------------------------------------------------------------------

_F32_SCRIPT = textwrap.dedent("""
    import sys
    import jax, jax.numpy as jnp, numpy as np
    assert not jax.config.jax_enable_x64
    from mjx_walker import config, walker
    from mjx_walker.step import step
    cfg = config.load_config(sys.argv[1])
    w = walker.make_walker(cfg)
    p = walker.params_from_config(cfg, dtype=jnp.float32)
    def chunk(p, s):
        def body(s, _):
            s = step(w, p, s)
            return s, s.qpos
        return jax.lax.scan(body, s, None, length=200)
    s = jax.jit(lambda p: walker.init_state(w, p))(p)
    f = jax.jit(chunk)
    qs = []
    for _ in range(int(sys.argv[3])):
        s, q = f(p, s)
        qs.append(np.asarray(q))
    np.savez(sys.argv[2], qpos=np.concatenate(qs), outcome=int(s.outcome))
""")


def test_float32_matches_float64_over_one_second(sim, cfg, tmp_path):
    """A float32 rollout (x64 off, in a subprocess) stays within float32 round-off of float64 over 1 s."""
    n = 2000
    script = tmp_path / "f32.py"
    script.write_text(_F32_SCRIPT)
    out = tmp_path / "f32.npz"
    env = dict(os.environ, JAX_ENABLE_X64="0",
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, str(script), str(REPO / "configs" / "substitute_gains.toml"), str(out),
                           str(n // CHUNK)], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Failed to import warp" not in proc.stdout + proc.stderr
    res = np.load(out)
    q32 = res["qpos"]
    assert q32.dtype == np.float32 and q32.shape == (n, 9)
    p64 = walker.params_from_config(cfg, dtype=jnp.float64)
    s64, r64 = sim.run(p64, n)
    q64 = r64["qpos"]
    assert q64.dtype == np.float64
    assert int(s64.outcome) == Outcome.WALKING and int(res["outcome"]) == Outcome.WALKING
    assert q64[-1, 0] > 0.8  # it did walk forward ~1 m in the second
    leg = list(sim.w.index.leg_qpos)
    d_x = np.abs(q32[:, 0] - q64[:, 0]).max()
    d_joint = np.abs(q32[:, leg] - q64[:, leg]).max()
    assert d_x < 1e-3, f"root x differs by {d_x:.2e} m"
    assert d_joint < 5e-3, f"joint angles differ by {d_joint:.2e} rad"
    assert np.abs(q32[:, leg] - q64[:, leg]).max() > 1e-7  # float32 is visibly float32


def test_float32_params_under_x64_are_refused(cfg):
    """Precision is process-wide: float32 params with x64 on are refused with a clear error."""
    with pytest.raises(ValueError, match="jax_enable_x64"):
        walker.params_from_config(cfg, dtype=jnp.float32)


# --------------------------------------------------------------------------------------------------
# outcome
# --------------------------------------------------------------------------------------------------

def test_hard_push_falls_and_state_is_frozen(sim, params):
    """A 200 N s backward shove knocks the walker over (FELL), and from then on the case is frozen."""
    n = 2000
    _, ref = sim.run(params, n)
    assert (ref["outcome"] == Outcome.WALKING).all(), "without the push the walker must survive 1 s"
    start, steps = 100, 200
    p = params.replace(push_force=_f64(-2000.0), push_start=jnp.asarray(start, jnp.int32),
                       push_steps=jnp.asarray(steps, jnp.int32))
    s, r = sim.run(p, n)
    assert int(s.outcome) == Outcome.FELL
    k = int(s.outcome_step) - 1  # record index of the state at which the fall was detected
    assert start < k < n - 100
    oc = r["outcome"]
    assert (oc[:k] == Outcome.WALKING).all() and (oc[k:] == Outcome.FELL).all()
    z, pitch = r["qpos"][:, 1], r["qpos"][:, 2]
    fell = (z < float(p.min_hip_height)) | (np.abs(pitch) > float(p.max_hat_pitch))
    assert fell[k] and not fell[:k].any()
    assert r["qpos"][k, 0] < ref["qpos"][k, 0] - 0.3  # pushed backward: behind the unpushed walker
    for f in FIELDS:  # frozen: nothing changes between the fall and the end
        np.testing.assert_array_equal(r[f][k:], np.broadcast_to(r[f][k], r[f][k:].shape))
    assert int(s.step) == k + 1


def test_stop_step_ends_a_case_as_survived(sim, params):
    """A case reaching its stop_step is frozen there with outcome WALKING (survived), not later."""
    p = params.replace(stop_step=jnp.asarray(150, jnp.int32))
    s, r = sim.run(p, CHUNK)
    assert int(s.step) == 150 and int(s.outcome) == Outcome.WALKING
    np.testing.assert_array_equal(r["qpos"][149:], np.broadcast_to(r["qpos"][149], r["qpos"][149:].shape))
    assert not np.array_equal(r["qpos"][148], r["qpos"][149])


def test_nan_velocity_is_unstable_not_fell(sim, params, w):
    """A non-finite state is UNSTABLE (numerics), never FELL, and stays latched."""
    s0 = sim.init(params)
    s0 = s0.replace(qvel=s0.qvel.at[w.index.leg_dof[1]].set(jnp.nan))
    s, r = sim.run(params, CHUNK, s=s0)
    assert int(s.outcome) == Outcome.UNSTABLE and int(s.outcome_step) == 1
    assert (r["outcome"] == Outcome.UNSTABLE).all()
    assert int(s.step) == 1  # frozen after the first step


def test_velocity_limit_is_unstable(sim, params, w):
    """|qvel| above outcome.max_abs_qvel (200) is UNSTABLE at once, even though the state is finite."""
    s0 = sim.init(params)
    s0 = s0.replace(qvel=s0.qvel.at[w.index.leg_dof[0]].set(500.0))
    s, r = sim.run(params, CHUNK, s=s0)
    assert int(s.outcome) == Outcome.UNSTABLE and int(s.outcome_step) == 1
    assert np.isfinite(r["qpos"]).all()


# --------------------------------------------------------------------------------------------------
# energy
# --------------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_passive_legs_only_lose_energy(cfg):
    """Fixed trunk, muscles off: the swinging legs' mechanical energy never rises; it falls by sum b qdot^2 dt."""
    wf = walker.make_walker(cfg, fixed_trunk=True)
    assert not wf.index.has_root and wf.mj_model.nv == 6
    simf = Sim(wf)
    p = walker.params_from_config(cfg)
    p = p.replace(f_max=jnp.zeros(9, jnp.float64), k_pe=jnp.zeros(9, jnp.float64), c_pd=jnp.zeros(9, jnp.float64))
    n = 1000  # 0.5 s
    s, r = simf.run(p, n)
    assert (r["grf"] == 0).all(), "feet must swing in the air"
    assert (r["outcome"] == Outcome.WALKING).all()
    mj = wf.mj_model
    mj.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    md = mujoco.MjData(mj)
    s0 = simf.init(p)
    qpos = np.concatenate([np.asarray(s0.qpos)[None], r["qpos"]])
    qvel = np.concatenate([np.asarray(s0.qvel)[None], r["qvel"]])
    E = np.empty(n + 1)
    for i in range(n + 1):
        md.qpos[:], md.qvel[:] = qpos[i], qvel[i]
        mujoco.mj_forward(mj, md)
        E[i] = md.energy.sum()
    md.qpos[:], md.qvel[:] = qpos[0], qvel[0]
    mujoco.mj_forward(mj, md)
    assert md.energy[1] > 1.0, f"initial kinetic energy {md.energy[1]:.3f} J"
    rise = np.max(E - np.minimum.accumulate(E))
    assert rise < 1e-3, f"energy rose by {rise:.3e} J"
    assert E[-1] < E[0] - 1.0
    b = np.asarray(mj.dof_damping)
    diss = (qvel[1:] ** 2 * b).sum(1).sum() * wf.dt
    np.testing.assert_allclose(E[0] - E[-1], diss, rtol=0.02)  # measured 0.3 %
