"""Static and sliding friction at the sole points (``ground.mu_static`` / ``ground.mu_sliding``, beyond the
paper; ``contact.sliding_point_forces``): the friction cone holds for any point state, a block on a slope
sticks below atan(mu_s) and slides above it at the kinetic acceleration, friction off is exactly the
paper's spring-damper, numpy and JAX agree, and the walker steps with friction on."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mjx_walker.config import walker_config as config
from mjx_walker.model import contact
from mjx_walker.model import state as state_mod
from mjx_walker.model import step as step_mod
from mjx_walker.model import walker

G = 9.81


def _points(rng, n):
    """Random point states: below and above ground, moving, stale anchors, any previous friction state."""
    x = rng.normal(0.0, 0.05, n)
    z = np.where(rng.random(n) < 0.8, -np.abs(rng.normal(0.0, 0.005, n)), np.abs(rng.normal(0.0, 0.005, n)))
    vx, vz = rng.normal(0.0, 0.5, n) * rng.choice([1e-4, 1.0], n), rng.normal(0.0, 0.2, n)
    anchor = x + rng.normal(0.0, 0.03, n)
    touching_prev = rng.random(n) < 0.7
    sliding_prev = rng.integers(-1, 2, n).astype(contact.SLIDING_DTYPE)
    return x, z, vx, vz, anchor, touching_prev, sliding_prev


def _plain(x, z, vx, vz, anchor, touching_prev, kx, cx, kz, cz):
    """The paper's spring-damper with no friction limit (the ground before friction existed)."""
    touching = z < 0.0
    anchor = np.where(touching & ~touching_prev, x, anchor)
    fz = np.where(touching, np.maximum(0.0, -kz * z - cz * vz), 0.0)
    fx = np.where(touching, -kx * (x - anchor) - cx * vx, 0.0)
    return fx, fz, anchor, touching


def _former_cap(x, z, vx, vz, anchor, touching_prev, kx, cx, kz, cz, mu):
    """The former single Coulomb cap ``ground.mu`` (stateless), as it was before static/sliding friction."""
    fx, fz, anchor, touching = _plain(x, z, vx, vz, anchor, touching_prev, kx, cx, kz, cz)
    cap = mu * fz
    slides = (mu > 0) & (np.abs(fx) > cap)
    fx_cap = np.clip(fx, -cap, cap)
    anchor = np.where(slides & (kx > 0), x + (fx_cap + cx * vx) / np.where(kx > 0, kx, 1.0), anchor)
    return np.where(slides, fx_cap, fx), fz, anchor, touching


# --------------------------------------------------------------------------------------------------
# (1) the friction cone, for any point state
# --------------------------------------------------------------------------------------------------

@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), kx=st.one_of(st.just(0.0), st.floats(1.0, 1e5)), cx=st.floats(0.0, 1e3),
       kz=st.floats(1.0, 1e6),
       cz=st.floats(0.0, 1e4), mu_s=st.floats(0.01, 3.0), ratio=st.floats(0.01, 1.0))
def test_force_stays_in_the_static_cone_and_a_sliding_point_at_the_kinetic_force(seed, kx, cx, kz, cz, mu_s, ratio):
    rng = np.random.default_rng(seed)
    x, z, vx, vz, anchor, tp, sp = _points(rng, 64)
    mu_k = mu_s * ratio
    fx, fz, a, touching, sliding = contact.sliding_point_forces(x, z, vx, vz, anchor, tp, sp, kx, cx, kz, cz,
                                                                mu_s, mu_k)
    tiny = 1e-9 * (1.0 + fz)
    assert np.all(np.abs(fx) <= mu_s * fz + tiny)
    s = sliding != 0
    assert np.all(np.abs(fx[s]) <= mu_k * fz[s] + tiny[s])
    np.testing.assert_allclose(np.abs(fx[s]), mu_k * fz[s], rtol=1e-12, atol=1e-12)  # exactly the kinetic force
    assert np.all(touching[s]) and not np.any(fx[~touching]) and not np.any(fz[~touching])
    assert set(np.unique(sliding)) <= {-1, 0, 1} and sliding.dtype == np.dtype(contact.SLIDING_DTYPE)
    # the anchor follows a sliding point: the spring-damper at the new anchor gives the applied force
    if kx > 0:
        np.testing.assert_allclose(-kx * (x[s] - a[s]) - cx * vx[s], fx[s], rtol=1e-9, atol=1e-6)
    # a point still sliding the way it slid is braked: kinetic friction opposes its velocity (it dissipates)
    kept = s & tp & touching & (sp == sliding) & (vx * sp > 0)
    assert np.all(fx[kept] * vx[kept] <= 0.0)
    # a sticking point below ground carries the anchored spring-damper, whose force is inside the static cone
    stick = touching & ~s
    np.testing.assert_array_equal(fx[stick], (-kx * (x - a) - cx * vx)[stick])
    # a fresh touchdown starts sticking whatever the stale state said: its anchor is its touchdown point
    fresh = touching & ~tp & ~s
    np.testing.assert_array_equal(a[fresh], x[fresh])


def test_sliding_state_machine_on_one_point():
    """Stick -> break loose -> slide at mu_k F_z -> stick again when the velocity reverses, step by step."""
    k = dict(kx=5e3, cx=100.0, kz=2.5e4, cz=500.0, mu_static=0.8, mu_sliding=0.5)
    z = -0.004  # F_z = 100 N at rest
    one = lambda x, vx, a, tp, sp: [np.asarray(v) for v in contact.sliding_point_forces(
        np.array([x]), np.array([z]), np.array([vx]), np.array([0.0]), np.array([a]), np.array([tp]),
        np.array([sp], contact.SLIDING_DTYPE), **k)]
    fx, fz, a, t, s = one(0.01, 0.0, 0.0, True, 0)  # spring force 50 N < 80 N: sticks
    assert s[0] == 0 and fx[0] == pytest.approx(-50.0) and a[0] == 0.0
    fx, fz, a, t, s = one(0.02, 0.0, 0.0, True, 0)  # 100 N > 80 N: breaks loose forward (the spring pulls back)
    assert s[0] == 1 and fx[0] == pytest.approx(-50.0) and a[0] == pytest.approx(0.02 - 50.0 / 5e3)
    fx, fz, a2, t, s = one(0.03, 0.1, a[0], True, 1)  # still moving forward: slides on at mu_k F_z
    assert s[0] == 1 and fx[0] == pytest.approx(-50.0)
    assert -5e3 * (0.03 - a2[0]) - 100.0 * 0.1 == pytest.approx(-50.0)  # the anchor followed
    fx, fz, a3, t, s = one(0.03, -0.01, a2[0], True, 1)  # reversed, spring inside the static cone: sticks
    assert s[0] == 0 and a3[0] == a2[0] and fx[0] == pytest.approx(-5e3 * (0.03 - a2[0]) + 1.0)
    fx, fz, a, t, s = one(0.03, 0.1, 0.0, True, 0)  # from sticking, 150 N + 10 N damper > 80 N: breaks loose
    assert s[0] == 1
    fx, fz, a, t, s = one(0.03, 0.1, 0.0, False, -1)  # a fresh touchdown: new anchor, stale state ignored
    assert a[0] == 0.03 and s[0] == 0 and fx[0] == pytest.approx(-10.0)
    # lifted above ground: no force, no friction state
    fx, fz, a, t, s = [np.asarray(v) for v in contact.sliding_point_forces(
        np.array([0.03]), np.array([0.001]), np.array([0.1]), np.array([0.0]), np.array([0.0]), np.array([True]),
        np.array([1], contact.SLIDING_DTYPE), **k)]
    assert fx[0] == 0.0 and fz[0] == 0.0 and s[0] == 0 and not t[0]


# --------------------------------------------------------------------------------------------------
# (2) a block on a slope
# --------------------------------------------------------------------------------------------------

def _slope(theta, mu_s, mu_k, seconds, *, m, kx, cx, kz, cz, dt, settled=True, v0=0.0):
    """Point masses on a ground tilted by ``theta`` (rad; gravity tilted instead, +x down the slope), each on
    one contact point, integrated by semi-implicit Euler as the walker is. Arrays over cases; starts in
    vertical equilibrium, at rest on its spring (``settled``: the horizontal spring already holding the
    slope's pull m g sin theta; else just placed, the spring unloaded) with velocity ``v0`` down the slope.
    Returns per-step records (steps, cases) of x, anchor, sliding, fx, fz."""
    theta, mu_s, mu_k, v0 = np.broadcast_arrays(*(np.asarray(v, float) for v in (theta, mu_s, mu_k, v0)))
    n = theta.shape
    gx, gz = G * np.sin(theta), -G * np.cos(theta)
    z = np.full(n, m * gz / kz)  # kz (-z) = m g cos theta
    x = np.zeros(n)
    anchor = x - (m * gx / kx if settled else 0.0)
    vx, vz = v0.copy(), np.zeros(n)
    touching, sliding = np.ones(n, bool), np.zeros(n, contact.SLIDING_DTYPE)
    rec = {k: [] for k in ("x", "anchor", "sliding", "fx", "fz")}
    for _ in range(int(round(seconds / dt))):
        fx, fz, anchor, touching, sliding = contact.sliding_point_forces(x, z, vx, vz, anchor, touching, sliding,
                                                                         kx, cx, kz, cz, mu_s, mu_k)
        vx = vx + dt * (fx / m + gx)
        vz = vz + dt * (fz / m + gz)
        x, z = x + dt * vx, z + dt * vz
        for k, v in (("x", x), ("anchor", anchor), ("sliding", sliding), ("fx", fx), ("fz", fz)):
            rec[k].append(v)
    return {k: np.asarray(v) for k, v in rec.items()}


@pytest.fixture(scope="module")
def ground(cfg):
    """The walker's own ground coefficients and dt, and a point mass carrying a quarter of a standing
    foot's share of body weight (M / 8)."""
    g = cfg.ground
    return dict(m=cfg.body.mass_kg / 8, kx=g.kx_N_m, cx=g.cx_Ns_m, kz=g.kz_N_m, cz=g.cz_Ns_m, dt=cfg.sim.dt_s)


def test_block_at_rest_below_the_static_angle_stays(ground):
    """Slopes below atan(mu_s) -- including those between atan(mu_k) and atan(mu_s), where only static
    friction holds -- leave a block at rest where it is for 2 s: it never slides and does not drift."""
    mu_s, mu_k = 0.9, 0.6
    tans = np.array([0.0, 0.3, 0.59, 0.7, 0.85, 0.89])  # 0.7 .. 0.89: above mu_k, below mu_s
    r = _slope(np.arctan(tans), mu_s, mu_k, 2.0, **ground)
    assert not r["sliding"].any()
    assert (r["anchor"] == r["anchor"][0]).all()
    assert np.abs(r["x"] - r["x"][0]).max() < 1e-9  # no drift at all (m)
    # just placed (the spring unloaded, so it overshoots to 1 + e^(-zeta pi / sqrt(1 - zeta^2)) of the pull):
    # it settles on its spring without slipping where the overshoot stays inside the static cone
    r = _slope(np.arctan([0.1, 0.3, 0.5]), mu_s, mu_k, 2.0, settled=False, **ground)
    assert not r["sliding"].any()
    late = r["x"][-int(0.5 / ground["dt"]):]
    x_eq = ground["m"] * G * np.sin(np.arctan([0.1, 0.3, 0.5])) / ground["kx"]  # the spring holding the pull
    assert np.abs(late - x_eq).max() < 0.05 * x_eq.max()


def test_block_above_the_static_angle_slides_at_the_kinetic_acceleration(ground):
    """Above atan(mu_s) a block placed at rest breaks loose and slides; once sliding it accelerates at
    g (sin theta - mu_k cos theta), with |F_x| = mu_k F_z, and never sticks again."""
    mu_s, mu_k = 0.9, 0.6
    theta = np.arctan([0.95, 1.2, 2.0])
    r = _slope(theta, mu_s, mu_k, 2.0, settled=False, **ground)
    dt = ground["dt"]
    late = slice(int(1.0 / dt), None)
    assert np.all(r["sliding"][late] == 1)
    np.testing.assert_allclose(np.abs(r["fx"][late]), mu_k * r["fz"][late], rtol=1e-12)
    t = dt * np.arange(r["x"].shape[0])[late]
    acc = np.array([2 * np.polyfit(t, r["x"][late, i], 2)[0] for i in range(theta.size)])
    np.testing.assert_allclose(acc, G * (np.sin(theta) - mu_k * np.cos(theta)), rtol=1e-3)


def test_static_and_kinetic_hysteresis_and_restick(ground):
    """Between atan(mu_k) and atan(mu_s) a block at rest stays but a sliding one keeps sliding (kinetic
    friction cannot stop it); below atan(mu_k) a sliding block stops, sticks again and stays."""
    mu_s, mu_k = 0.9, 0.6
    dt = ground["dt"]
    between = np.arctan(0.75)
    r = _slope(between, mu_s, mu_k, 1.5, v0=0.3, **ground)
    assert np.all(r["sliding"][int(0.1 / dt):] == 1)
    v_end = (r["x"][-1] - r["x"][-2]) / dt
    assert v_end == pytest.approx(0.3 + 1.5 * G * (np.sin(between) - mu_k * np.cos(between)), rel=0.02)
    below = np.arctan(0.3)
    a = G * (mu_k * np.cos(below) - np.sin(below))  # deceleration while sliding
    r = _slope(below, mu_s, mu_k, 2.0, v0=0.5, **ground)
    stop = int(0.5 / a / dt)  # the sliding phase lasts v0 / a
    assert r["sliding"][:stop - 20].all() and not r["sliding"][stop + 200:].any()  # one slide, then sticks
    assert (r["anchor"][stop + 200:] == r["anchor"][-1]).all()  # stuck for good: no drift
    # it stopped where Coulomb friction stops it, v0^2 / (2 a) down the slope (then its spring, stretched by
    # mu_k F_z when it stuck, relaxes to the slope's pull m g sin theta: a few mm back, anchor fixed)
    assert r["x"].max() == pytest.approx(0.5 ** 2 / (2 * a), rel=0.01)


# --------------------------------------------------------------------------------------------------
# (3) friction off is the paper's ground; ground.mu is the former cap
# --------------------------------------------------------------------------------------------------

K = dict(kx=5.0e3, cx=1.0e2, kz=2.5e4, cz=5.0e2)


def test_friction_off_is_exactly_the_plain_spring_damper():
    rng = np.random.default_rng(7)
    x, z, vx, vz, anchor, tp, sp = _points(rng, 500)
    want = _plain(x, z, vx, vz, anchor, tp, **K)
    for mu_k in (0.0, 0.5):  # mu_static = 0 is off, whatever mu_sliding says
        got = contact.sliding_point_forces(x, z, vx, vz, anchor, tp, sp, **K, mu_static=0.0, mu_sliding=mu_k)
        for g, w_ in zip(got[:4], want):
            np.testing.assert_array_equal(g, w_)
        assert not got[4].any()  # a stale sliding state is dropped
    got = contact.point_forces(x, z, vx, vz, anchor, tp, **K)  # the stateless form, mu = 0
    for g, w_ in zip(got, want):
        np.testing.assert_array_equal(g, w_)


def test_mu_is_the_former_cap_and_equals_static_sliding_friction_on_a_first_step():
    rng = np.random.default_rng(8)
    x, z, vx, vz, anchor, tp, sp = _points(rng, 500)
    sticking = np.zeros_like(sp)
    got = contact.sliding_point_forces(x, z, vx, vz, anchor, tp, sticking, **K, mu_static=0.6, mu_sliding=0.6)
    old = _former_cap(x, z, vx, vz, anchor, tp, **K, mu=0.6)
    for g, w_ in zip(got[:4], old):
        np.testing.assert_array_equal(g, w_)  # every point sticking at the start: the former cap, bit for bit
    for g, w_ in zip(contact.point_forces(x, z, vx, vz, anchor, tp, **K, mu=0.6), old):
        np.testing.assert_array_equal(g, w_)  # ground.mu is the former cap, whatever the point did before
    # the ground stage picks the cap where mu > 0 (carrying no sliding state), else static/sliding friction
    cap = contact.ground_forces(x, z, vx, vz, anchor, tp, sp, **K, mu=0.6, mu_static=0.0, mu_sliding=0.0)
    for g, w_ in zip(cap[:4], old):
        np.testing.assert_array_equal(g, w_)
    assert not cap[4].any() and np.array_equal(cap[5], np.abs(_former_cap(x, z, vx, vz, anchor, tp, **K, mu=0.0)[0]) > 0.6 * old[1])
    fr = contact.ground_forces(x, z, vx, vz, anchor, tp, sp, **K, mu=0.0, mu_static=0.9, mu_sliding=0.7)
    want = contact.sliding_point_forces(x, z, vx, vz, anchor, tp, sp, **K, mu_static=0.9, mu_sliding=0.7)
    for g, w_ in zip(fr[:5], want):
        np.testing.assert_array_equal(g, w_)
    assert np.array_equal(fr[5], want[4] != 0)
    # the config: ground.mu is its own parameter, the pair stays off
    a = walker.params_from_config(config.load_config(None, {"ground.mu": 0.7}), xp=np)
    assert float(a.mu) == 0.7 and float(a.mu_static) == float(a.mu_sliding) == 0.0
    off = walker.params_from_config(config.load_config(None), xp=np)
    assert float(off.mu) == float(off.mu_static) == float(off.mu_sliding) == 0.0  # off by default


def test_friction_config_is_validated_with_the_field_and_its_range():
    ok = config.load_config(None, {"ground.mu_static": 0.9, "ground.mu_sliding": 0.8}).ground
    assert ok.friction == (0.9, 0.8)
    with pytest.raises(config.ConfigError, match=r"ground\.mu_sliding = 0\.95: allowed range is \[0, ground\.mu_static\]"):
        config.load_config(None, {"ground.mu_static": 0.9, "ground.mu_sliding": 0.95})
    with pytest.raises(config.ConfigError, match=r"ground\.mu_sliding = 0\.5: allowed range is \[0, ground\.mu_static\] = \[0, 0\]"):
        config.load_config(None, {"ground.mu_sliding": 0.5})
    with pytest.raises(config.ConfigError, match=r"ground\.mu_sliding = 0 with ground\.mu_static = 0\.9: allowed range is \(0, 0\.9\]"):
        config.load_config(None, {"ground.mu_static": 0.9})
    with pytest.raises(config.ConfigError, match=r"ground\.mu = 0\.5: the Coulomb cap is one friction model .* not both"):
        config.load_config(None, {"ground.mu": 0.5, "ground.mu_static": 0.9, "ground.mu_sliding": 0.8})
    with pytest.raises(config.ConfigError, match=r"ground\.mu_static = -0\.1: allowed range is \[0, 10\]"):
        config.load_config(None, {"ground.mu_static": -0.1})


def test_damper_weights_leave_a_sliding_points_x_damper_explicit():
    fz = np.array([[100.0, 0.0, 50.0, 20.0], [0.0, 10.0, 10.0, 10.0]])
    touching = np.array([[True, True, True, False], [False, True, True, True]])
    sliding = np.array([[0, 0, 1, 0], [0, -1, 0, 0]], contact.SLIDING_DTYPE)
    wx, wz = contact.damper_weights(fz, touching, sliding, 100.0, 500.0)
    np.testing.assert_array_equal(wx, [[100.0, 100.0, 0.0, 0.0], [0.0, 0.0, 100.0, 100.0]])
    np.testing.assert_array_equal(wz, [[500.0, 0.0, 500.0, 0.0], [0.0, 500.0, 500.0, 500.0]])


# --------------------------------------------------------------------------------------------------
# (4) numpy == JAX
# --------------------------------------------------------------------------------------------------

def test_jax_equals_numpy():
    rng = np.random.default_rng(9)
    args = _points(rng, 400)
    mu = (0.9, 0.7)
    want = contact.sliding_point_forces(*args, **K, mu_static=mu[0], mu_sliding=mu[1])
    jargs = [jnp.asarray(a) for a in args]
    jk = {k: jnp.asarray(v) for k, v in K.items()}
    f = jax.jit(lambda *a: contact.sliding_point_forces(*a, **jk, mu_static=jnp.asarray(mu[0]),
                                                        mu_sliding=jnp.asarray(mu[1])))
    for got in (contact.sliding_point_forces(*jargs, **jk, mu_static=jnp.asarray(mu[0]), mu_sliding=jnp.asarray(mu[1])),
                f(*jargs)):
        for g, w_ in zip(got, want):
            assert np.asarray(g).dtype == np.asarray(w_).dtype
            np.testing.assert_allclose(np.asarray(g), w_, rtol=1e-12, atol=1e-12)
    assert 20 < int((want[4] != 0).sum()) < 380  # the sample has sliding and sticking points


# --------------------------------------------------------------------------------------------------
# the state: a new per-point field, initial value, save and restore
# --------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def s0(w, params):
    """The walker's initial state (jitted: eager MJX kinematics takes far longer than compiling it)."""
    return jax.jit(lambda p: walker.init_state(w, p))(params)


def test_sliding_state_is_initialised_saved_and_restored(s0):
    s = jax.device_get(s0)
    assert s.sliding.shape == (2, 4) and s.sliding.dtype == np.dtype(contact.SLIDING_DTYPE) and not s.sliding.any()
    arrays = state_mod.to_arrays(s.replace(sliding=np.array([[0, 1, -1, 0]] * 2, contact.SLIDING_DTYPE)))
    back = state_mod.from_arrays(arrays)
    np.testing.assert_array_equal(back.sliding, arrays["sliding"])
    assert back.sliding.dtype == np.dtype(contact.SLIDING_DTYPE)
    # a state saved before the field existed restores as every point sticking (what friction off carries)
    old = {k: v for k, v in arrays.items() if k != "sliding"}
    for like in (None, s):
        r = state_mod.from_arrays(old, like)
        np.testing.assert_array_equal(r.sliding, np.zeros((2, 4)))
        assert r.sliding.dtype == np.dtype(contact.SLIDING_DTYPE)
    batch = {k: np.stack([v, v]) for k, v in old.items()}  # a saved batch
    assert state_mod.from_arrays(batch).sliding.shape == (2, 2, 4)


# --------------------------------------------------------------------------------------------------
# (5) the walker steps with friction on; with it off the step is the plain formula's
# --------------------------------------------------------------------------------------------------

STEPS = 400  # 0.2 s at dt = 0.5 ms


def _rollout(w):
    def run(p, s):
        def body(s, _):
            s = step_mod.step(w, p, s)
            return s, (s.grf, s.sliding)
        return jax.lax.scan(body, s, None, length=STEPS)
    return jax.jit(run)


@pytest.fixture(scope="module")
def friction_runs(cfg, w, params, s0):
    d = config.config_to_dict(cfg)
    d["ground"].update(mu_static=0.9, mu_sliding=0.8)
    p_on = walker.params_from_config(config.config_from_dict(d))
    run = _rollout(w)  # one program for both: friction is data (WalkerParams), not the compiled model
    return run, p_on, params, s0, run(p_on, s0), run(params, s0)


def test_walker_steps_with_friction_on(friction_runs):
    run, p_on, p_off, s0, (s, (grf, sliding)), _ = friction_runs
    grf, sliding = np.asarray(grf), np.asarray(sliding)
    assert np.isfinite(np.asarray(s.qpos)).all() and np.isfinite(np.asarray(s.qvel)).all()
    assert int(s.outcome) == 0 and int(s.n_touchdown.sum()) >= 1
    # the foot forces respect the cone: |sum F_x| <= sum |F_x| <= mu_s sum F_z
    assert np.all(np.abs(grf[..., 0]) <= 0.9 * grf[..., 1] + 1e-9)
    assert set(np.unique(sliding)) <= {-1, 0, 1} and (sliding != 0).any()  # friction acted


def test_friction_off_walker_step_is_the_plain_formulas_bit_for_bit(friction_runs, w, monkeypatch):
    """With friction off the jitted walker step equals, bit for bit, the step whose ground stage is the
    paper's spring-damper with no friction machinery at all (the ground before friction existed)."""
    run, p_on, p_off, s0, _, (s_off, rec_off) = friction_runs

    def plain(x, z, vx, vz, anchor, touching_prev, sliding_prev, kx, cx, kz, cz, mu, mu_static, mu_sliding):
        touching = z < 0.0
        anchor = jnp.where(touching & ~touching_prev, x, anchor)
        fz = jnp.where(touching, jnp.maximum(0.0, -kz * z - cz * vz), 0.0)
        fx = jnp.where(touching, -kx * (x - anchor) - cx * vx, 0.0)
        return fx, fz, anchor, touching, jnp.zeros_like(sliding_prev), jnp.zeros_like(touching)

    monkeypatch.setattr(contact, "ground_forces", plain)
    s_ref, rec_ref = _rollout(w)(p_off, s0)  # a fresh jit: traced with the plain ground
    for a, b in zip(jax.tree_util.tree_leaves((s_off, rec_off)), jax.tree_util.tree_leaves((s_ref, rec_ref))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(s_off.n_touchdown.sum()) >= 1  # the feet were on the ground: a real comparison


@pytest.mark.slow
def test_ground_mu_walks_with_the_former_cap_bit_for_bit(cfg, w, s0, monkeypatch):
    """``ground.mu`` keeps the stateless cap it has had since version 0.2 (the friction maps and findings
    were measured with it): the jitted step equals, bit for bit, the step whose ground stage is the
    former cap alone."""
    d = config.config_to_dict(cfg)
    d["ground"].update(mu=0.6)
    p_cap = walker.params_from_config(config.config_from_dict(d))
    s_new, rec_new = _rollout(w)(p_cap, s0)

    def former(x, z, vx, vz, anchor, touching_prev, sliding_prev, kx, cx, kz, cz, mu, mu_static, mu_sliding):
        fx, fz, anchor, touching = contact.point_forces(x, z, vx, vz, anchor, touching_prev, kx, cx, kz, cz, mu)
        free = contact.point_forces(x, z, vx, vz, anchor, touching_prev, kx, cx, kz, cz, 0.0)[0]
        return fx, fz, anchor, touching, jnp.zeros_like(sliding_prev), touching & (jnp.abs(free) > mu * fz)

    monkeypatch.setattr(contact, "ground_forces", former)
    s_ref, rec_ref = _rollout(w)(p_cap, s0)
    for a, b in zip(jax.tree_util.tree_leaves((s_new, rec_new)), jax.tree_util.tree_leaves((s_ref, rec_ref))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.asarray(rec_new[1]).any()  # the cap carries no sliding state
