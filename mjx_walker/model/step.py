"""The step: one dt of one case, as a list of small pure stages (paper Secs. 2-3).

1. ``_position``: MJX kinematics, COM quantities and the joint-space inertia at the current qpos
   (with ``sim.dynamics = "planar"``: the same quantities, bias and passive forces included, in
   closed form, ``planar``);
2. ``_ground``: spring-damper forces at the 8 sole points (Sec. 2.1, ``contact``; with
   ``ground.mu`` a Coulomb cap, ``ground.mu_static > 0`` static and sliding friction with each point's
   sliding state carried), foot
   contact with hysteresis, touchdown / lift-off / heel-contact events;
3. rhythm generator: oscillator phases (eqs. 4, 6, 7; ``oscillators``), the reset mode a per-case
   value, the events possibly delayed (``delays``);
4. pattern formation and muscles: eq. (5) on (possibly delayed, per reflex loop) muscle lengths, an
   optional feedforward pattern and trunk-pitch term (``controller``), optional motor delay and
   activation dynamics, tensions (eqs. 1-2) and joint torques (eq. 3);
5. the push (``push``): a generalized force J^T F of the horizontal force at the HAT COM;
6. ``_integrate``: bias and passive forces, then MuJoCo's semi-implicit Euler (joint viscosity implicit;
   with ``sim.contact_damping = "implicit"`` the ground dampers too, ``contact.damping_matrix``);
7. outcome rules (``outcome``) and the per-case tally; a case that had ended is frozen.

Only qpos/qvel, the ground's per-point anchors and sliding states and the controller's own state are carried (``state.State``); MuJoCo's derived
quantities are recomputed from a template each step. MJX's ``fwd_position``/``fwd_acceleration``
are not called: their first factorization and solve of M would be thrown away by the Euler step,
which factors M + dt D itself.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_walker.model import contact
from mjx_walker.model import delays
from mjx_walker.model import linalg
from mjx_walker.model import muscles
from mjx_walker.model import oscillators
from mjx_walker.model import outcome
from mjx_walker.model import planar
from mjx_walker.model import push
from mjx_walker.model import walker
from mjx_walker.model._mjx import mjx
from mjx_walker.model._xp import usum
from mjx_walker.model.state import Outcome, State, WalkerParams, done


def _position(w: walker.Walker, s: State):
    if w.planar is not None:  # the same quantities in closed form (sim.dynamics = "planar")
        return planar.position(w.planar, s.qpos, s.qvel)
    m = w.mjx_model
    d = walker.data_of(w, s.qpos, s.qvel)
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    return mjx.crb(m, d)


def _ground(w: walker.Walker, p: WalkerParams, s: State, d):
    """Sole-point forces as generalized forces, and the foot-contact bookkeeping."""
    pts = walker.sole_points_world(w, p, d)
    jac = walker.sole_jacobians(w, d, pts)
    vel = usum(jac * s.qvel[:, None], -2)
    fx, fz, anchor, touching, sliding, x_explicit = contact.ground_forces(
        pts[..., 0], pts[..., 2], vel[..., 0], vel[..., 2], s.anchor, s.touching, s.sliding, p.kx, p.cx, p.kz, p.cz,
        p.mu, p.mu_static, p.mu_sliding)
    force = jnp.stack([fx, jnp.zeros_like(fx), fz], axis=-1)
    qfrc = usum(usum(usum(jac * force[..., None, :], -1), 1), 0)
    foot_fz = usum(fz)
    in_contact, touchdown, liftoff = contact.foot_contact(foot_fz, s.in_contact, p.contact_on, p.contact_off)
    hc = contact.heel_contact(touchdown, s.last_liftoff, s.step, p.min_swing)
    grf = jnp.stack([usum(fx), foot_fz], axis=-1)
    dampers = (jac, *contact.damper_weights(fz, touching, x_explicit, p.cx, p.cz)) if w.implicit_contact else None
    return qfrc, grf, anchor, touching, sliding, in_contact, touchdown, liftoff, hc, dampers


def _muscles(w: walker.Walker, p: WalkerParams, s: State, history, frozen):
    """Activations (2, 9) and joint torques (2, 3); eq. (5) sees delayed lengths, eq. (2) the true ones."""
    theta, theta_dot = walker.leg_angles(w, s.qpos, s.qvel)
    L, L_dot = walker.muscle_state(p, theta, theta_dot)
    on = s.step >= p.delay_start
    tr = walker.trunk_term(w, p, s.qpos, s.qvel, s.in_contact)
    prop, fb = delays.delayed(history.prop, s.step, walker.prop_signal(L, L_dot, tr), jnp.where(on, p.delay_prop, 0),
                              frozen)
    u = walker.excitation(p, fb[0], fb[1], s.phi, None if tr is None else fb[2])
    motor, u = delays.delayed(history.motor, s.step, u, jnp.where(on, p.delay_motor, 0), frozen)
    # First-order activation dynamics (exact exponential step), separate rise and fall constants.
    tau = jnp.where(u > s.act, p.tau_rise, p.tau_fall)
    a_dyn = s.act + (u - s.act) * (1.0 - jnp.exp(-w.dt / tau))
    a = jnp.where((p.act_dynamics > 0) & on, a_dyn, u)
    F = muscles.force(a, L, L_dot, p.f_max, p.l_bar, p.k_pe, p.c_pd, p.v_max)
    return a, muscles.joint_torque(F, p.arms), history.replace(prop=prop, motor=motor)


def _integrate(w: walker.Walker, d, qfrc, dampers=None):
    """Semi-implicit Euler. ``dampers`` (sole-point Jacobians, wx, wz; ``sim.contact_damping = "implicit"``):
    the ground dampers' C = J^T c J made implicit beside the joint viscosity D, (M + dt (D + C)) qacc = f,
    so the damper forces act at the end-of-step velocity."""
    if w.planar is not None:  # bias and passive forces came with the position stage
        f, mass = d.qfrc_passive - d.qfrc_bias + qfrc, d.mass
    else:
        m = w.mjx_model
        d = d.replace(qfrc_applied=qfrc)
        d = mjx.com_vel(m, d)
        d = mjx.passive(m, d)
        d = mjx.rne(m, d)
        d = d.replace(qfrc_smooth=d.qfrc_passive - d.qfrc_bias + qfrc)
        if dampers is None:
            return mjx.euler(m, d)
        f, mass = d.qfrc_smooth, walker.full_mass(w, d)
    damping = jnp.diag(jnp.asarray(w.mj_model.dof_damping, d.qvel.dtype))
    if dampers is not None:
        damping = damping + contact.damping_matrix(*dampers)
    return walker.advance(w, d, linalg.cho_solve_small(mass + w.dt * damping, f))


def _tally(w: walker.Walker, p: WalkerParams, s: State, d, hc_right):
    t = s.tally
    after = s.step >= push.start(p, s)
    hat_z = d.xipos[w.index.hat_body, 2]
    k = t.hc_after.shape[0]
    count = hc_right & after
    write = count & (jnp.arange(k) == t.n_hc_after)  # the next free slot (none once all k are used)
    hc_after = jnp.where(write, s.step, t.hc_after)
    recent = jnp.where(hc_right, jnp.concatenate([t.hc_recent[1:], s.step[None]]), t.hc_recent)
    return t.replace(min_hat_z=jnp.where(after, jnp.minimum(t.min_hat_z, hat_z), t.min_hat_z),
                     hc_after=hc_after, n_hc_after=t.n_hc_after + count, hc_recent=recent)


def _orbit(w: walker.Walker, p: WalkerParams, s: State, qpos, qvel, phi, last_hc_right):
    """(on_orbit count, accepted): ``orbit_lag`` steps after each right heel contact after the push, is
    the state within ``orbit_scale`` of the unperturbed gait's states as long after its heel contact (all
    of qpos but x, qvel, phases)? With lag > 0 the comparison is against the orbit between one step before
    and one step after that, so it does not depend on the step at which a heel contact is detected."""
    if not w.index.has_root:
        return s.on_orbit, s.accepted
    after = last_hc_right >= push.start(p, s) + p.push_steps  # the heel contact came after the push
    check = (s.step - last_hc_right == p.orbit_lag) & after & (p.orbit_strides > 0)
    # the distance only where a check is due (once a stride): in the fused kernel the other steps skip it
    # (engine.lanes' cond); under vmap both branches run and the select keeps the same values
    dist = jax.lax.cond(check, lambda: outcome.orbit_distance(qpos, qvel, phi, p.orbit_q, p.orbit_v, p.orbit_phi,
                                                               p.orbit_scale),
                        lambda: jnp.full((), jnp.inf, qpos.dtype))
    near = dist <= 1.0
    # a heel contact before the last one's check came (a stride shorter than the lag) breaks the run
    missed = (last_hc_right == s.step) & (s.step - s.last_hc[0] < p.orbit_lag)
    count = jnp.where(check, jnp.where(near, s.on_orbit + 1, 0), jnp.where(missed, 0, s.on_orbit))
    count = count.astype(s.on_orbit.dtype)
    return count, s.accepted | (check & (count >= p.orbit_strides))


def step(w: walker.Walker, p: WalkerParams, s: State) -> State:
    """Advance one case by one step of dt (see module docstring). Pure; jit- and vmap-able."""
    idx = w.index
    stop = done(p, s)
    d = _position(w, s)
    qfrc, grf, anchor, touching, sliding, in_contact, touchdown, liftoff, hc, dampers = _ground(w, p, s, d)

    # Rhythm generator (eqs. 4, 6, 7): the reset mode is data; the events may reach it late.
    events, ev = delays.delayed(s.history.events, s.step, jnp.stack([touchdown, liftoff]),
                                jnp.where(s.step >= p.delay_start, p.delay_contact, 0), stop)
    on = s.step >= p.reset_start
    phi, phi_hat = oscillators.step(s.phi, s.phi_hat, ev[0], ev[1], on & ((p.reset_mode & 1) != 0),
                                    on & ((p.reset_mode & 2) != 0), p.omega, p.k_delta, p.k_hat, p.phi_cont,
                                    p.phi_off, w.dt)

    # Pattern formation and muscles (eqs. 1-3, 5), driven by the phases at the start of the step.
    act, tau, history = _muscles(w, p, s, s.history.replace(events=events), stop)
    qfrc = walker.put_add(qfrc, idx.leg_dof, tau.reshape(6)) + push.generalized_force(w, p, s, d)
    d = _integrate(w, d, qfrc, dampers)
    if dampers is not None:  # record the ground force the step applied: its dampers at the new velocity
        jac, wx, wz = dampers
        dv = usum(jac * (d.qvel - s.qvel)[:, None], -2)
        grf = grf - jnp.stack([usum(wx * dv[..., 0]), usum(wz * dv[..., 2])], axis=-1)

    n = s.step + 1
    code, stall_x = outcome.check(w, p, n, d.qpos, d.qvel, s.stall_x)
    last_hc = jnp.where(hc, s.step, s.last_hc)
    on_orbit, accepted = _orbit(w, p, s, d.qpos, d.qvel, phi, last_hc[0])
    new = State(
        qpos=d.qpos, qvel=d.qvel, step=n, phi=phi, phi_hat=phi_hat, in_contact=in_contact, touching=touching,
        anchor=anchor, sliding=sliding, outcome=code, outcome_step=jnp.where(code != Outcome.WALKING, n, -1).astype(jnp.int32),
        stall_x=stall_x, n_touchdown=s.n_touchdown + touchdown, n_liftoff=s.n_liftoff + liftoff,
        last_touchdown=jnp.where(touchdown, s.step, s.last_touchdown),
        last_liftoff=jnp.where(liftoff, s.step, s.last_liftoff),
        n_hc=s.n_hc + hc, last_hc=last_hc,
        grf=grf.astype(s.grf.dtype), act=act.astype(s.act.dtype), push_at=push.arm(p, s, hc[0]),
        on_orbit=on_orbit, accepted=accepted & (code == Outcome.WALKING),
        tally=_tally(w, p, s, d, hc[0]), history=history,
    )
    # An ended case is frozen at its last valid state (its outcome latched). The delay histories froze
    # themselves slot by slot (above), so the select does not copy them.
    frozen = jax.tree_util.tree_map(lambda a, b: jnp.where(stop, a, b), s.replace(history=None),
                                    new.replace(history=None))
    return frozen.replace(history=history)

