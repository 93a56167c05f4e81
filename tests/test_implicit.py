"""The implicit ground damper (``sim.contact_damping = "implicit"``, issue 8): its matrix is the exact
velocity derivative of the ground forces, the small Cholesky solve is exact, and with no damper to treat
the implicit step is MuJoCo's explicit one."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_walker.config import walker_config as config
from mjx_walker.model import contact
from mjx_walker.model import linalg
from mjx_walker.model import step as step_mod
from mjx_walker.model import walker


def test_small_cholesky_solve_matches_numpy():
    rng = np.random.default_rng(3)
    for n in (1, 3, 9):
        a = rng.normal(size=(n, n))
        a = a @ a.T + n * np.eye(n)
        b = rng.normal(size=n)
        x = np.asarray(linalg.cho_solve_small(jnp.asarray(a), jnp.asarray(b)))
        np.testing.assert_allclose(a @ x, b, atol=1e-10)
        np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-10, atol=1e-12)


@pytest.fixture(scope="module")
def sunk(w, params):
    """The initial state lowered 2 cm into the ground (several sole points below it), moving."""
    s = walker.init_state(w, params)
    z = int(np.flatnonzero(np.asarray(w.mj_model.jnt_type) == 2)[1])  # the root's vertical slide
    return s.replace(qpos=s.qpos.at[z].add(-0.02))


@pytest.mark.slow
def test_damping_matrix_is_minus_the_ground_forces_velocity_derivative(w, params, sunk):
    wi = dataclasses.replace(w, implicit_contact=True)
    d = step_mod._position(wi, sunk)
    out = step_mod._ground(wi, params, sunk, d)
    damp, touching = np.asarray(contact.damping_matrix(*out[-1])), np.asarray(out[3])
    assert touching.sum() >= 2 and np.abs(damp).max() > 10.0  # points in contact: a real test

    def qfrc(qvel):
        return step_mod._ground(wi, params, sunk.replace(qvel=qvel), d)[0]

    dfdv = np.asarray(jax.jacfwd(qfrc)(sunk.qvel))
    np.testing.assert_allclose(damp, -dfdv, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(damp, damp.T, atol=1e-9)
    assert np.linalg.eigvalsh(damp).min() > -1e-9  # a damper dissipates: C is positive semi-definite
    assert step_mod._ground(w, params, sunk, d)[-1] is None  # explicit (default): no matrix is built


@pytest.mark.slow
def test_implicit_step_without_ground_damping_equals_the_explicit_step(cfg, sunk):
    no_damp = config.load_config(None, {"ground.cx_Ns_m": 0.0, "ground.cz_Ns_m": 0.0})
    p = walker.params_from_config(dataclasses.replace(cfg, ground=no_damp.ground))
    w_exp = walker.make_walker(cfg)
    w_imp = dataclasses.replace(w_exp, implicit_contact=True)
    a = step_mod.step(w_exp, p, sunk)
    b = step_mod.step(w_imp, p, sunk)
    np.testing.assert_allclose(np.asarray(b.qvel), np.asarray(a.qvel), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(b.qpos), np.asarray(a.qpos), rtol=1e-12, atol=1e-12)
    # with the dampers on, the two differ (the implicit one damps at the end-of-step velocity)
    p_d = walker.params_from_config(cfg)
    diff = np.abs(np.asarray(step_mod.step(w_imp, p_d, sunk).qvel) - np.asarray(step_mod.step(w_exp, p_d, sunk).qvel))
    assert diff.max() > 1e-6


def test_contact_damping_is_a_compiled_model_choice_and_validated():
    with pytest.raises(config.ConfigError, match="sim.contact_damping"):
        config.load_config(None, {"sim.contact_damping": "semi"})
    cfg = config.load_config(None, {"sim.contact_damping": "implicit"})
    assert walker.make_walker(cfg).implicit_contact
    assert not walker.make_walker(config.load_config(None)).implicit_contact


@pytest.mark.slow
def test_recorded_ground_force_is_the_force_the_implicit_step_applied(cfg, params, sunk):
    """The GRF recorded after an implicit step is the force the step applied: the start-of-step force
    with each damper evaluated at the end-of-step velocity (F - c J dv), not the start-of-step force."""
    w_imp = dataclasses.replace(walker.make_walker(cfg), implicit_contact=True)
    d = step_mod._position(w_imp, sunk)
    out = step_mod._ground(w_imp, params, sunk, d)
    jac, wx, wz = out[-1]
    new = step_mod.step(w_imp, params, sunk)
    dv = np.einsum("fpvi,v->fpi", np.asarray(jac), np.asarray(new.qvel - sunk.qvel))
    applied_z = np.asarray(out[1])[..., 1] - (np.asarray(wz) * dv[..., 2]).sum(-1)
    np.testing.assert_allclose(np.asarray(new.grf)[..., 1], applied_z, rtol=1e-12, atol=1e-9)
    assert np.abs(np.asarray(new.grf) - np.asarray(out[1])).max() > 1e-6  # differs from the start-of-step force
