"""The closed-form planar dynamics (``sim.dynamics = "planar"``, issue 8) is MJX's model to rounding:
kinematics, inertia, bias and passive forces, point Jacobians, single steps and a walking second."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_walker.config import walker_config as config
from mjx_walker.model import planar
from mjx_walker.model import push
from mjx_walker.model import walker
from mjx_walker.model import step as step_mod
from mjx_walker.model._mjx import mjx


def _mjx_full(w, qpos, qvel):
    m = w.mjx_model
    d = walker.data_of(w, qpos, qvel)
    for f in (mjx.kinematics, mjx.com_pos, mjx.crb, mjx.com_vel, mjx.passive, mjx.rne):
        d = f(m, d)
    return d


@pytest.mark.slow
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


@pytest.mark.slow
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
    # the planar walker's own initial state and stick figure (its kinematics in closed form) are MJX's
    sp = walker.init_state(wp, p)
    for x, y in zip(jax.tree_util.tree_leaves(sp), jax.tree_util.tree_leaves(s0)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(walker.stick_points(wp, p, a.qpos)),
                               np.asarray(walker.stick_points(w, p, a.qpos)), rtol=0, atol=1e-12)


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


GENERAL_TREE = """<mujoco><compiler angle="radian"/><option gravity="0.5 0 -9.81"/><worldbody>
  <body pos="0.1 0.2 1">
    <inertial pos="0.05 0 0.1" mass="2" diaginertia="0.1 0.2 0.3"/>
    <joint type="slide" armature="0.1" damping="0.7" axis="1 0 0"/>
    <joint type="slide" damping="0.2" axis="0.6 0 0.8"/>
    <joint damping="0.1" axis="0 -1 0"/>
    <body pos="0.3 0.15 -0.2">
      <inertial pos="0.1 0 -0.2" mass="1.5" diaginertia="0.05 0.07 0.09"/>
      <joint damping="0.3" armature="0.05" axis="0 1 0"/>
      <joint type="slide" damping="0.4" axis="0 0 1"/>
      <body pos="0 -0.1 -0.4">
        <inertial pos="0.2 0 0.05" mass="0.7" diaginertia="0.01 0.03 0.02"/>
        <joint axis="0 1 0"/>
        <joint type="slide" axis="1 0 0"/>
        <joint axis="0 -1 0"/>
      </body>
    </body>
    <body pos="-0.2 0 0.1"><inertial pos="0.1 0 0.1" mass="0.3" diaginertia="0.01 0.02 0.03"/></body>
  </body></worldbody></mujoco>"""
"""Beyond the walker: oblique and nested slides, slides after hinges in one body, both hinge signs,
y offsets at several depths, armature and damping on slides, gravity with an x component."""


def test_a_general_planar_tree_equals_mujoco_c():
    m = mujoco.MjModel.from_xml_string(GENERAL_TREE)
    t = planar.tree(m)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(5)
    for _ in range(4):
        d.qpos[:], d.qvel[:] = rng.normal(0, 0.8, m.nq), rng.normal(0, 2.0, m.nv)
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        k = planar.position(t, jnp.asarray(d.qpos), jnp.asarray(d.qvel))
        for name, a, b in (("M", k.mass, M), ("bias", k.qfrc_bias, d.qfrc_bias), ("passive", k.qfrc_passive,
                           d.qfrc_passive), ("xpos", k.xpos, d.xpos), ("xipos", k.xipos, d.xipos),
                           ("xmat", k.xmat, d.xmat.reshape(-1, 3, 3))):
            np.testing.assert_allclose(np.asarray(a), b, atol=1e-12, err_msg=name)
        for b in range(1, m.nbody):
            p = d.xipos[b] + np.array([0.1, 0.0, 0.05])
            ref = np.zeros((3, m.nv))
            mujoco.mj_jac(m, d, ref, None, p, b)
            np.testing.assert_allclose(np.asarray(planar.point_jacobian(t, k, jnp.asarray(p), t.moves[b])).T, ref,
                                       atol=1e-12, err_msg=f"jacobian of body {b}")


@pytest.mark.parametrize("change, what", [
    (lambda m: m.qpos0.__setitem__(2, 0.4), "reference position"),
    (lambda m: setattr(m.opt, "disableflags", m.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_GRAVITY), "GRAVITY"),
    (lambda m: setattr(m.opt, "disableflags", m.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_DAMPER), "DAMPER"),
    (lambda m: setattr(m.opt, "disableflags", m.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_SPRING), "SPRING"),
    (lambda m: setattr(m.opt, "disableflags", m.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_EULERDAMP),
     "EULERDAMP"),
    (lambda m: m.body_gravcomp.__setitem__(2, 1.0), "gravity compensation"),
    (lambda m: setattr(m.opt, "density", 1.2), "fluid"),
])
def test_model_features_planar_does_not_model_are_refused(change, what):
    m = mujoco.MjModel.from_xml_string(GENERAL_TREE)
    change(m)
    with pytest.raises(ValueError, match=f"sim.dynamics = 'planar'.*{what}"):
        planar.tree(m)


def test_dynamics_is_a_validated_compiled_model_choice():
    with pytest.raises(config.ConfigError, match="sim.dynamics"):
        config.load_config(None, {"sim.dynamics": "warp"})
    a, b = config.load_config(None), config.load_config(None, {"sim.dynamics": "planar"})
    assert a.sim.dynamics == "mjx"
    from mjx_walker.model import body
    assert body.model_key(a) != body.model_key(b) and body.is_model_key("sim.dynamics")


def test_bench_rows_name_the_dynamics():
    from mjx_walker.experiments import bench
    row = bench.raw_row(config.load_config(None, {"sim.dynamics": "planar"}), 2, 0.01)
    assert row["dynamics"] == "planar" and row["steps"] == 2 * 20 and row["steps_per_s"] > 0
