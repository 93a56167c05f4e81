"""Unit tests of the paper's equations (Aoi et al. 2008, eqs. 1-7) and of the reference kinematics.

No MJX model is compiled here: these call the pure functions of ``muscles``, ``contact``,
``oscillators`` and ``reference`` directly, so they are fast.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_walker.model import body
from mjx_walker.config import walker_config as config
from mjx_walker.model import contact
from mjx_walker.model import muscles
from mjx_walker.model import oscillators
from mjx_walker.model import reference
from mjx_walker.config.walker_config import MUSCLES

MI = {m: i for i, m in enumerate(MUSCLES)}
NEUTRAL = np.array([0.0, -0.52, 0.0])

# Anatomy: sign of dL for a positive rotation of (hip, knee, ankle). Hip + = flexion, knee + = extension
# (knee angle increases toward straight), ankle + = dorsiflexion. 0: the muscle does not cross the joint.
ANATOMY = {
    "IL": (-1, 0, 0),    # hip flexor
    "GM": (+1, 0, 0),    # hip extensor
    "VA": (0, -1, 0),    # knee extensor
    "BFS": (0, +1, 0),   # knee flexor
    "TA": (0, 0, -1),    # ankle dorsiflexor
    "SO": (0, 0, +1),    # ankle plantarflexor
    "RF": (-1, -1, 0),   # hip flexor + knee extensor
    "BFL": (+1, +1, 0),  # hip extensor + knee flexor
    "GC": (0, +1, +1),   # knee flexor + plantarflexor
}


@pytest.fixture(scope="module")
def mus(cfg):
    """Muscle parameter arrays (9,) / (9, 3) straight from the config."""
    ms = [cfg.muscle(n) for n in MUSCLES]
    return {
        "l_bar": np.array([m.l_bar_m for m in ms]),
        "arms": np.array([[m.arm_hip_m, m.arm_knee_m, m.arm_ankle_m] for m in ms]),
        "theta_bar": np.array([cfg.joints.neutral_hip_rad, cfg.joints.neutral_knee_rad,
                               cfg.joints.neutral_ankle_rad]),
    }


# --------------------------------------------------------------------------------------------------
# eq. (2): force-length k(xi) and force-velocity h(eta)
# --------------------------------------------------------------------------------------------------

def test_force_length_is_one_at_optimum_and_peaks_there():
    """k(xi): the CE produces F-bar at L = L-bar (k(1) = 1) and that is its maximum (xi in 0.9..1.1)."""
    assert abs(float(muscles.force_length(1.0)) - 1.0) < 1e-3
    xi = np.linspace(0.5, 1.5, 2001)
    k = np.asarray(muscles.force_length(jnp.asarray(xi)))
    assert 0.9 <= xi[np.argmax(k)] <= 1.1
    assert k.max() < 1.0 + 1e-3
    # the curve falls off on both sides of the optimum
    assert k[0] < 0.8 and k[-1] < 0.9


def test_force_velocity_is_one_isometric_and_increasing():
    """h(eta): h(0) = 1 exactly (isometric), shortening lowers and lengthening raises the force."""
    assert float(muscles.force_velocity(0.0)) == 1.0
    eta = jnp.linspace(-2.0, 2.0, 401)
    h = np.asarray(muscles.force_velocity(eta))
    assert np.all(np.diff(h) > 0)
    assert h[0] < 0.01 and 1.99 < h[-1] <= 2.0


# --------------------------------------------------------------------------------------------------
# eq. (1): muscle length; eq. (3): joint torque
# --------------------------------------------------------------------------------------------------

def test_length_is_l_bar_at_neutral_posture(mus):
    """Eq. (1): L_m = L-bar_m at the neutral angles (0, -0.52, 0) rad."""
    np.testing.assert_allclose(mus["theta_bar"], NEUTRAL)
    L = np.asarray(muscles.length(jnp.asarray(NEUTRAL), mus["l_bar"], mus["arms"], mus["theta_bar"]))
    np.testing.assert_allclose(L, mus["l_bar"], rtol=0, atol=1e-15)


@pytest.mark.parametrize("joint", [0, 1, 2], ids=config.JOINTS)
def test_length_change_matches_anatomy(mus, joint):
    """Eq. (1): +0.1 rad at a joint shortens/lengthens each muscle as its anatomy says, by arm * 0.1."""
    dth = np.zeros(3)
    dth[joint] = 0.1
    L0 = np.asarray(muscles.length(jnp.asarray(NEUTRAL), mus["l_bar"], mus["arms"], mus["theta_bar"]))
    L1 = np.asarray(muscles.length(jnp.asarray(NEUTRAL + dth), mus["l_bar"], mus["arms"], mus["theta_bar"]))
    dL = L1 - L0
    for name, signs in ANATOMY.items():
        i = MI[name]
        expected = signs[joint]
        if expected == 0:
            assert dL[i] == 0.0, f"{name} does not cross {config.JOINTS[joint]} but dL = {dL[i]}"
        else:
            assert np.sign(dL[i]) == expected, f"{name}: dL = {dL[i]:+.4f} m for +0.1 rad at {config.JOINTS[joint]}"
            np.testing.assert_allclose(abs(dL[i]), 0.1 * mus["arms"][i, joint], rtol=1e-12)


def test_velocity_is_time_derivative_of_length(mus):
    """dL/dt of ``velocity`` equals the finite-difference rate of eq. (1)."""
    rng = np.random.default_rng(0)
    th = NEUTRAL + rng.normal(0, 0.3, 3)
    thd = rng.normal(0, 3.0, 3)
    dt = 1e-6
    Lp = muscles.length(jnp.asarray(th + dt * thd), mus["l_bar"], mus["arms"], mus["theta_bar"])
    Lm = muscles.length(jnp.asarray(th - dt * thd), mus["l_bar"], mus["arms"], mus["theta_bar"])
    np.testing.assert_allclose(muscles.velocity(jnp.asarray(thd), mus["arms"]), (Lp - Lm) / (2 * dt),
                               rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("name", MUSCLES)
def test_unit_tension_torque_shortens_muscle(mus, name):
    """Eq. (3): a muscle pulling alone turns each joint it crosses the way that shortens it, no other."""
    F = np.zeros(9)
    F[MI[name]] = 1.0
    tau = np.asarray(muscles.joint_torque(jnp.asarray(F), mus["arms"]))
    for j, s in enumerate(ANATOMY[name]):
        if s == 0:
            assert tau[j] == 0.0
        else:
            # shortening direction is -sign(dL/dtheta); its magnitude is the moment arm (F = 1 N)
            assert np.sign(tau[j]) == -s, f"{name}: torque {tau[j]:+.3f} at {config.JOINTS[j]}"
            np.testing.assert_allclose(abs(tau[j]), mus["arms"][MI[name], j], rtol=1e-12)


def test_torque_is_transpose_of_length_jacobian(mus):
    """Virtual work: tau . dtheta = -F . dL for any tensions F and rotation dtheta (eq. 3 = -J^T of eq. 1)."""
    rng = np.random.default_rng(1)
    for arms in (mus["arms"], rng.uniform(0, 0.1, (9, 3))):
        for _ in range(5):
            F = rng.uniform(0, 3000, 9)
            th = NEUTRAL + rng.normal(0, 0.3, 3)
            dth = rng.normal(0, 0.05, 3)
            dL = (muscles.length(jnp.asarray(th + dth), mus["l_bar"], arms, mus["theta_bar"])
                  - muscles.length(jnp.asarray(th), mus["l_bar"], arms, mus["theta_bar"]))
            tau = muscles.joint_torque(jnp.asarray(F), arms)
            lhs, rhs = float(tau @ dth), float(-(F * dL).sum())
            assert abs(lhs - rhs) <= 1e-9 * max(1.0, abs(rhs))


def test_force_is_f_max_isometric_at_l_bar(cfg, mus):
    """Eq. (2): full activation at L = L-bar, no motion: F = F-bar (k(1) h(0) = 1, no PE, no PD force)."""
    f_max = np.array([cfg.muscle(n).f_max_N for n in MUSCLES])
    k_pe = np.array([cfg.muscle(n).k_pe_N for n in MUSCLES])
    c_pd = np.array([cfg.muscle(n).c_pd_Ns_m for n in MUSCLES])
    F = muscles.force(jnp.ones(9), jnp.asarray(mus["l_bar"]), jnp.zeros(9), f_max, mus["l_bar"], k_pe, c_pd,
                      cfg.muscles.v_max_m_s)
    np.testing.assert_allclose(F, f_max, rtol=1e-3)
    # a passive muscle stretched 2 cm pulls with the PE spring only: k_PE (exp(15 * 0.02) - 1)
    F_pe = muscles.force(jnp.zeros(9), jnp.asarray(mus["l_bar"] + 0.02), jnp.zeros(9), f_max, mus["l_bar"],
                         k_pe, c_pd, cfg.muscles.v_max_m_s)
    np.testing.assert_allclose(F_pe, k_pe * (math.exp(0.3) - 1.0), rtol=1e-12)


# --------------------------------------------------------------------------------------------------
# Sec. 3.2: ankle gains
# --------------------------------------------------------------------------------------------------

def test_ankle_gains_match_paper(cfg):
    """Sec. 3.2: ankle gains 1.9 / 7.4 Mgh (double support) and 0.95 / 3.7 Mgh (single), +-10 %."""
    g = muscles.ankle_gains(cfg)
    for key, target in (("flexion_double", 1.9), ("extension_double", 7.4),
                        ("flexion_single", 0.95), ("extension_single", 3.7)):
        assert abs(g[key] / target - 1.0) < 0.10, f"{key} = {g[key]:.3f}, paper {target}"
    assert g["flexion_double"] == pytest.approx(2 * g["flexion_single"], rel=1e-12)
    assert g["extension_double"] == pytest.approx(2 * g["extension_single"], rel=1e-12)


def test_ankle_gains_independent_recomputation(cfg):
    """Ankle gain = sum kappa arm^2 F-bar / L-bar (TA; SO + GC) / (M g h), h = standing COM above the ankle."""
    b = cfg.body
    leg = b.thigh_length_m + b.shank_length_m
    M = b.mass_kg
    # COM height above the ankle standing straight, from the segment table (Winter fractions)
    h = (b.hat_mass_fraction * (leg + b.hat_com_fraction * b.hat_length_m)
         + 2 * b.thigh_mass_fraction * (leg - b.thigh_com_fraction * b.thigh_length_m)
         + 2 * b.shank_mass_fraction * (1 - b.shank_com_fraction) * b.shank_length_m
         - 2 * b.foot_mass_fraction * b.foot_com_below_m)
    assert body.standing_com_height(cfg) == pytest.approx(h, rel=1e-12)
    assert 0.7 < h < 0.9  # near the hip (0.73 m above the ankle), as for a person
    mgh = M * b.gravity_m_s2 * h
    kappa = cfg.controller.kappa

    def gain(names):
        return sum(kappa * cfg.muscle(n).arm_ankle_m ** 2 * cfg.muscle(n).f_max_N / cfg.muscle(n).l_bar_m
                   for n in names) / mgh

    g = muscles.ankle_gains(cfg)
    assert g["flexion_single"] == pytest.approx(gain(["TA"]), rel=1e-10)
    assert g["extension_single"] == pytest.approx(gain(["SO", "GC"]), rel=1e-10)


# --------------------------------------------------------------------------------------------------
# Sec. 2.1: ground contact
# --------------------------------------------------------------------------------------------------

GROUND = dict(kx=5.0e3, cx=1.0e2, kz=2.5e4, cz=5.0e2)


def _pf(x, z, vx, vz, anchor, prev):
    out = contact.point_forces(jnp.asarray(x, float), jnp.asarray(z, float), jnp.asarray(vx, float),
                               jnp.asarray(vz, float), jnp.asarray(anchor, float), jnp.asarray(prev),
                               **GROUND)
    return [np.asarray(o) for o in out]


def test_no_ground_force_above_ground():
    """A point above the ground (z > 0) feels no force, whatever its velocity or stale anchor."""
    fx, fz, anchor, touching = _pf([0.1, 0.3], [1e-6, 0.05], [1.0, -2.0], [-1.0, 0.5], [0.0, 0.0], [True, False])
    np.testing.assert_array_equal(fx, 0.0)
    np.testing.assert_array_equal(fz, 0.0)
    np.testing.assert_array_equal(touching, [False, False])


def test_vertical_force_spring_damper_never_pulls():
    """Below ground F_z = -k_z z - c_z v_z, clipped at 0: the ground pushes, never pulls."""
    z = np.array([-0.002, -0.002, -0.002, -0.01])
    vz = np.array([-0.1, 0.0, 0.5, 0.2])  # the third rises fast: spring + damper < 0
    fx, fz, _, touching = _pf(np.zeros(4), z, np.zeros(4), vz, np.zeros(4), np.ones(4, bool))
    expected = np.maximum(0.0, -GROUND["kz"] * z - GROUND["cz"] * vz)
    np.testing.assert_allclose(fz, expected, rtol=1e-12)
    np.testing.assert_allclose(fz[:2], [100.0, 50.0], rtol=1e-12)
    assert fz[2] == 0.0 and fz[3] == pytest.approx(150.0)
    assert touching.all()
    assert np.all(fz >= 0.0)


def test_horizontal_anchor_set_at_touchdown_kept_and_reset():
    """F_x = -k_x (x - x0) - c_x v_x with x0 the touchdown point, kept while below ground, renewed on re-touchdown."""
    # step 1: first penetration at x = 0.20 -> anchor = 0.20, no spring force yet (only damping)
    fx, _, anchor, touching = _pf(0.20, -0.001, 0.3, -0.1, -99.0, False)
    assert touching and anchor == 0.20
    assert fx == pytest.approx(-GROUND["cx"] * 0.3)
    # step 2: still below ground and slid 1 cm forward: anchor kept, spring pulls back
    fx, _, anchor, touching = _pf(0.21, -0.001, 0.0, 0.0, anchor, touching)
    assert anchor == 0.20
    assert fx == pytest.approx(-GROUND["kx"] * 0.01)
    # step 3: lifted above ground: no force
    fx, fz, anchor, touching = _pf(0.25, 0.002, 0.0, 0.1, anchor, touching)
    assert not touching and fx == 0.0 and fz == 0.0
    # step 4: lands again at x = 0.40: new anchor, no spring force from the old one
    fx, _, anchor, touching = _pf(0.40, -0.001, 0.0, -0.1, anchor, touching)
    assert touching and anchor == 0.40 and fx == 0.0


def test_foot_contact_hysteresis():
    """A foot lands when its vertical force exceeds contact_on and leaves only when it falls below contact_off."""
    forces = [0.0, 15.0, 25.0, 15.0, 11.0, 9.0, 15.0, 19.0, 21.0]
    on, off = 20.0, 10.0
    state = jnp.asarray(False)
    seq, td, lo = [], [], []
    for f in forces:
        state, t, l = contact.foot_contact(jnp.asarray(f), state, on, off)
        seq.append(bool(state)); td.append(bool(t)); lo.append(bool(l))
    assert seq == [False, False, True, True, True, False, False, False, True]
    assert [i for i, t in enumerate(td) if t] == [2, 8]
    assert [i for i, l in enumerate(lo) if l] == [5]


# --------------------------------------------------------------------------------------------------
# eqs. (4), (6), (7): oscillators
# --------------------------------------------------------------------------------------------------

OMEGA = 2 * math.pi
DT = 1e-3


@jax.jit
def _osc_run(phi0, phi_hat0, td, lo, reset_contact, reset_off, k_delta, k_hat, phi_cont, phi_off):
    """Integrate oscillators.step over the event sequences td, lo (n, 2); returns (phi, phi_hat) (n, 2)."""
    def f(c, ev):
        phi, hat = oscillators.step(c[0], c[1], ev[0], ev[1], reset_contact, reset_off, OMEGA, k_delta, k_hat,
                                    phi_cont, phi_off, DT)
        return (phi, hat), (phi, hat)
    _, (phi, hat) = jax.lax.scan(f, (phi0, phi_hat0), (td, lo))
    return phi, hat


def _no_events(n):
    return jnp.zeros((n, 2), bool), jnp.zeros((n, 2), bool)


def test_oscillators_lock_in_antiphase_at_omega():
    """Eq. (4): from any offset the legs lock in anti-phase (phi - psi -> pi) within 5 s and turn at omega."""
    n = 6000
    for phi0 in ([0.3, 1.0], [2.0, 2.5], [5.0, 0.2]):
        p0 = jnp.asarray(phi0)
        phi, hat = _osc_run(p0, p0, *_no_events(n), False, False, 1.0, 10.0, 0.0, 0.59 * 2 * math.pi)
        phi = np.asarray(phi)
        diff = np.asarray(oscillators.wrap(phi[:, 0] - phi[:, 1]))
        assert abs(abs(diff[0]) - math.pi) > 1.0  # started far from anti-phase
        assert abs(abs(diff[4999]) - math.pi) < 1e-2, f"offset {diff[4999]:.4f} after 5 s from {phi0}"
        un = np.unwrap(phi, axis=0)
        rate = (un[-1] - un[-1001]) / (1000 * DT)
        np.testing.assert_allclose(rate, OMEGA, rtol=1e-3)
        # no reset enabled: phi_hat is phi
        np.testing.assert_array_equal(np.asarray(hat), phi)
        assert phi.min() >= 0.0 and phi.max() < 2 * math.pi


def test_in_phase_is_unstable():
    """Eq. (4): in-phase (phi = psi) is an unstable equilibrium; a small offset grows toward anti-phase."""
    p0 = jnp.asarray([1.0, 1.0 + 1e-3])
    phi, _ = _osc_run(p0, p0, *_no_events(3000), False, False, 1.0, 10.0, 0.0, 0.0)
    d = np.abs(np.asarray(oscillators.wrap(phi[:, 0] - phi[:, 1])))
    assert d[-1] > 100 * 1e-3


def test_reset_jumps_phi_hat_at_events():
    """Eq. (6): touchdown sets phi_hat to phi_cont exactly, liftoff to phi_off; the other leg is untouched."""
    phi_cont, phi_off = 0.4, 0.59 * 2 * math.pi
    p0 = jnp.asarray([2.0, 2.0 + math.pi])
    # touchdown of the right leg with the contact reset on
    phi, hat = oscillators.step(p0, p0, jnp.array([True, False]), jnp.array([False, False]), True, False,
                                OMEGA, 1.0, 10.0, phi_cont, phi_off, DT)
    assert float(hat[0]) == phi_cont
    assert float(hat[1]) != phi_cont and abs(float(hat[1]) - float(phi[1])) < 1e-12
    # the reset does not touch phi itself at the event step (phi only catches up afterwards)
    assert abs(float(phi[0]) - (2.0 + OMEGA * DT)) < 1e-12
    # liftoff of the left leg with the foot-off reset on
    phi, hat = oscillators.step(p0, p0, jnp.array([False, False]), jnp.array([False, True]), False, True,
                                OMEGA, 1.0, 10.0, phi_cont, phi_off, DT)
    assert float(hat[1]) == pytest.approx(phi_off, abs=1e-15)
    # events whose reset is not enabled do nothing
    phi, hat = oscillators.step(p0, p0, jnp.array([True, False]), jnp.array([False, True]), False, False,
                                OMEGA, 1.0, 10.0, phi_cont, phi_off, DT)
    np.testing.assert_array_equal(hat, phi)
    assert abs(float(hat[0]) - phi_cont) > 1.0


@pytest.mark.parametrize("k_delta,lo,hi", [(0.0, 0.95, 1.05), (1.0, 0.5, 2.0)])
def test_phi_catches_up_with_phi_hat_exponentially(k_delta, lo, hi):
    """Eq. (7): after a reset, phi - phi_hat decays like exp(-K_hat t) (K_hat = 10/s; 0.3 s -> exp(-3))."""
    n = 301
    td = jnp.zeros((n, 2), bool).at[0, 0].set(True)
    lo_ev = jnp.zeros((n, 2), bool)
    p0 = jnp.asarray([2.0, 2.0 + math.pi])
    phi, hat = _osc_run(p0, p0, td, lo_ev, True, False, k_delta, 10.0, 0.0, 0.0)
    gap = np.abs(np.asarray(oscillators.wrap(phi[:, 0] - hat[:, 0])))
    assert gap[0] == pytest.approx(2.0 + OMEGA * DT, abs=1e-9)  # phi_hat jumped to phi_cont = 0
    assert np.all(np.diff(gap) < 0)  # monotone catch-up
    ratio = gap[300] / gap[0]
    expected = math.exp(-10.0 * 0.3)
    assert lo * expected < ratio < hi * expected, f"ratio {ratio:.4f} vs exp(-3) = {expected:.4f}"


# --------------------------------------------------------------------------------------------------
# Sec. 3.2: reference kinematics
# --------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def plain_curves(cfg):
    """Fourier fit of the default reference with offsets zeroed (scale 1, no shift)."""
    rc = dataclasses.replace(cfg.reference, offset_hip_rad=0.0, offset_knee_rad=0.0, offset_ankle_rad=0.0,
                             scale_hip=1.0, scale_knee=1.0, scale_ankle=1.0, shift_hip_cycle=0.0,
                             shift_knee_cycle=0.0, shift_ankle_cycle=0.0)
    return rc, reference.reference_curves(rc)


def _angles(rcurves, phi):
    return reference.desired_angles(rcurves.coef, rcurves.offset, rcurves.scale, rcurves.shift_rad,
                                    np.asarray(phi, float))


def test_fourier_fit_reproduces_winter_stride(plain_curves):
    """The n-harmonic fit reproduces Winter's measured stride to < 0.5 deg RMS at every joint."""
    rc, curves = plain_curves
    phase, ang = reference.winter_stride(rc.hip_source)
    assert phase.shape == (70,) and ang.shape == (70, 3)
    th, _ = _angles(curves, phase)
    rms_deg = np.rad2deg(np.sqrt(((th - ang) ** 2).mean(0)))
    assert np.all(rms_deg < 0.5), rms_deg
    # sanity of the data's convention: knee flexion negative (peak ~ -65 deg in swing, at most ~3 deg of
    # hyperextension at terminal swing), the thigh swings over more than 30 deg
    assert ang[:, 1].max() < 0.1 and ang[:, 1].min() < -1.0
    assert np.rad2deg(ang[:, 0].max() - ang[:, 0].min()) > 30


def test_reference_is_periodic(plain_curves, cfg):
    """theta*(phi + 2 pi) = theta*(phi): the reference is one stride, repeated."""
    phi = np.linspace(0, 2 * np.pi, 37)
    for curves in (plain_curves[1], reference.reference_curves(cfg.reference)):
        a, da = _angles(curves, phi)
        b, db = _angles(curves, phi + 2 * np.pi)
        np.testing.assert_allclose(a, b, atol=1e-12)
        np.testing.assert_allclose(da, db, atol=1e-10)
        np.testing.assert_allclose(a[0], a[-1], atol=1e-12)


def test_reference_derivative_matches_finite_difference(cfg):
    """d theta*/d phi equals the central finite difference of theta*, also with scale and shift applied."""
    rc = dataclasses.replace(cfg.reference, scale_knee=1.3, shift_ankle_cycle=0.1, offset_hip_rad=0.05)
    for curves in (reference.reference_curves(cfg.reference), reference.reference_curves(rc)):
        phi = np.linspace(0.01, 2 * np.pi - 0.01, 50)
        h = 1e-6
        _, d = _angles(curves, phi)
        fd = (_angles(curves, phi + h)[0] - _angles(curves, phi - h)[0]) / (2 * h)
        np.testing.assert_allclose(d, fd, atol=1e-6)


def test_reference_transform_offset_scale_shift(cfg, plain_curves):
    """theta* = mean + offset + scale (f(phi - 2 pi shift) - mean): the config's transform does that."""
    _, plain = plain_curves
    phi = np.linspace(0, 2 * np.pi, 25)
    base, _ = _angles(plain, phi)
    # default config: only the ankle is offset, by +0.0628 rad
    dflt, _ = _angles(reference.reference_curves(cfg.reference), phi)
    np.testing.assert_allclose(dflt - base, np.broadcast_to([0.0, 0.0, 0.0628], base.shape), atol=1e-12)
    rc = dataclasses.replace(plain_curves[0], scale_knee=2.0, shift_hip_cycle=0.25)
    mod, _ = _angles(reference.reference_curves(rc), phi)
    mean_knee = plain.coef[0, 1]
    np.testing.assert_allclose(mod[:, 1] - mean_knee, 2.0 * (base[:, 1] - mean_knee), atol=1e-12)
    shifted, _ = _angles(plain, phi - 0.5 * np.pi)
    np.testing.assert_allclose(mod[:, 0], shifted[:, 0], atol=1e-12)


def test_desired_angles_harmonics_by_recurrence_equal_the_fourier_series(plain_curves):
    """``desired_angles`` builds cos(k x), sin(k x) by angle addition: its angles and slopes equal the
    series a0 + sum_k a_k cos(k x) + b_k sin(k x) and its derivative summed directly, to rounding in
    float64 and to 1e-5 rad in float32 (jnp, as the engine runs it), over phases of several cycles."""
    import jax.numpy as jnp
    _, curves = plain_curves
    coef = np.asarray(curves.coef, float)
    n = (coef.shape[0] - 1) // 2
    phi = np.linspace(-7.0, 13.0, 401)
    x = phi[:, None] - curves.shift_rad
    k = np.arange(1, n + 1)[:, None, None]
    a, b = coef[1:n + 1][:, None, :], coef[n + 1:][:, None, :]
    direct = coef[0] + curves.offset + curves.scale * (a * np.cos(k * x) + b * np.sin(k * x)).sum(0)
    slope = curves.scale * (k * (b * np.cos(k * x) - a * np.sin(k * x))).sum(0)
    th, dth = _angles(curves, phi)
    np.testing.assert_allclose(th, direct, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dth, slope, rtol=0, atol=1e-11)
    f32 = lambda v: jnp.asarray(v, jnp.float32)
    th32, dth32 = reference.desired_angles(f32(coef), f32(curves.offset), f32(curves.scale),
                                           f32(curves.shift_rad), f32(phi), xp=jnp)
    assert th32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(th32), direct, rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(dth32), slope, rtol=0, atol=1e-4)
