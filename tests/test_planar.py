"""The closed-form planar dynamics (``sim.dynamics = "planar"``, issue 8) is MJX's model to rounding:
kinematics, inertia, bias and passive forces, point Jacobians, single steps and a walking second."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_walker import config, planar, push, walker
from mjx_walker import step as step_mod
from mjx_walker._mjx import mjx


def _mjx_full(w, qpos, qvel):
    m = w.mjx_model
    d = walker.data_of(w, qpos, qvel)
    for f in (mjx.kinematics, mjx.com_pos, mjx.crb, mjx.com_vel, mjx.passive, mjx.rne):
        d = f(m, d)
    return d


@pytest.mark.parametrize("fixed_trunk", [False, True])
def test_planar_quantities_equal_mjx(cfg, params, fixed_trunk):
    w = walker.make_walker(cfg, fixed_trunk=fixed_trunk)
    t = planar.tree(w.mj_model)
    wp = dataclasses.replace(w, planar=t)
    rng = np.random.default_rng(11)
    for _ in range(4):
        q = jnp.asarray(rng.normal(0.0, 0.7, w.mj_model.nq))
        v = jnp.asarray(rng.normal(0.0, 3.0, w.mj_model.nv))
        d, k = _mjx_full(w, q, v), planar.position(t, q, v)
        M = np.asarray(mjx.full_m(w.mjx_model, d))
        np.testing.assert_allclose(np.asarray(k.mass), M, atol=1e-12)
        np.testing.assert_allclose(np.asarray(k.qfrc_bias), np.asarray(d.qfrc_bias), atol=1e-11)
        np.testing.assert_allclose(np.asarray(k.qfrc_passive), np.asarray(d.qfrc_passive), atol=1e-12)
        for f in ("xpos", "xipos"):
            np.testing.assert_allclose(np.asarray(getattr(k, f)), np.asarray(getattr(d, f)), atol=1e-12, err_msg=f)
        np.testing.assert_allclose(np.asarray(k.xmat), np.asarray(d.xmat).reshape(-1, 3, 3), atol=1e-12)
        pts = walker.sole_points_world(w, params, d)
        np.testing.assert_allclose(np.asarray(walker.sole_points_world(wp, params, k)), np.asarray(pts), atol=1e-12)
        np.testing.assert_allclose(np.asarray(walker.sole_jacobians(wp, k, pts)),
                                   np.asarray(walker.sole_jacobians(w, d, pts)), atol=1e-12)
        if not fixed_trunk:
            p = params.replace(push_force=jnp.asarray(80.0), push_start=jnp.asarray(0, jnp.int32))
            s = walker.init_state(w, p)
            f_mjx = np.asarray(push.generalized_force(w, p, s, d))
            np.testing.assert_allclose(np.asarray(push.generalized_force(wp, p, s, k)), f_mjx, atol=1e-12)
            assert abs(f_mjx[w.index.root_dof[0]] - 80.0) < 1e-9
        # a real test: the state moves, so velocity-dependent bias terms are present
        assert np.abs(np.asarray(d.qfrc_bias) - np.asarray(_mjx_full(w, q, 0 * v).qfrc_bias)).max() > 1.0
        assert np.linalg.eigvalsh(np.asarray(k.mass)).min() > 0


@pytest.mark.parametrize("damping", ["explicit", "implicit"])
def test_planar_step_and_a_walking_second_equal_mjx(damping):
    cfg = config.load_config(None, {"sim.contact_damping": damping})
    w = walker.make_walker(cfg)
    wp = walker.make_walker(config.load_config(None, {"sim.contact_damping": damping, "sim.dynamics": "planar"}))
    assert w.planar is None and wp.planar is not None
    p = walker.params_from_config(cfg).replace(push_force=jnp.asarray(150.0),
                                                push_start=jnp.asarray(1500, jnp.int32))
    s0 = walker.init_state(w, p)

    def run(wx, n):
        return jax.jit(lambda s: jax.lax.fori_loop(0, n, lambda i, s: step_mod.step(wx, p, s), s))(s0)

    a, b = run(w, 2000), run(wp, 2000)  # 1 s, the push included, several contacts
    assert int(a.n_hc.sum()) >= 2 and int(a.outcome) == 0
    for f in ("qpos", "qvel", "phi", "grf"):
        np.testing.assert_allclose(np.asarray(getattr(b, f)), np.asarray(getattr(a, f)), rtol=1e-7, atol=1e-7,
                                   err_msg=f)
    np.testing.assert_array_equal(np.asarray(b.touching), np.asarray(a.touching))
    assert int(b.n_hc.sum()) == int(a.n_hc.sum())


def _model(joint: str, quat: str = "1 0 0 0") -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(f"""<mujoco><worldbody><body quat="{quat}">{joint}
      <inertial pos="0 0 0.1" mass="1" diaginertia="0.1 0.1 0.1"/></body></worldbody></mujoco>""")


@pytest.mark.parametrize("joint, quat, what", [
    ('<joint type="hinge" axis="1 0 0"/>', "1 0 0 0", "turn about y"),
    ('<joint type="slide" axis="0 1 0"/>', "1 0 0 0", "leaves the x-z plane"),
    ('<joint type="ball"/>', "1 0 0 0", "nq != nv"),
    ('<joint type="hinge" axis="0 1 0"/>', "0.7071068 0 0 0.7071068", "rotated"),
    ('<joint type="hinge" axis="0 1 0" pos="0 0 0.2"/>', "1 0 0 0", "not at its body's origin"),
])
def test_a_model_that_is_not_planar_is_refused(joint, quat, what):
    with pytest.raises(ValueError, match=f"sim.dynamics = 'planar'.*{what}"):
        planar.tree(_model(joint, quat))
    planar.tree(_model('<joint type="hinge" axis="0 1 0"/>'))  # the planar one is accepted


def test_dynamics_is_a_validated_compiled_model_choice():
    with pytest.raises(config.ConfigError, match="sim.dynamics"):
        config.load_config(None, {"sim.dynamics": "warp"})
    a, b = config.load_config(None), config.load_config(None, {"sim.dynamics": "planar"})
    assert a.sim.dynamics == "mjx"
    from mjx_walker import body
    assert body.model_key(a) != body.model_key(b) and body.is_model_key("sim.dynamics")


def test_bench_rows_name_the_dynamics():
    from mjx_walker import bench
    row = bench.raw_row(config.load_config(None, {"sim.dynamics": "planar"}), 2, 0.01)
    assert row["dynamics"] == "planar" and row["steps"] == 2 * 20 and row["steps_per_s"] > 0
