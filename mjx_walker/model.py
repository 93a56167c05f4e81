"""The walker: parameters, state and the pure-JAX step (paper Secs. 2-3).

``make_walker(cfg)`` builds the static part (the MJX model and name-resolved indices);
``params_from_config(cfg)`` the numeric part (a pytree of arrays that can be batched over cases);
``init_state(w, p)`` and ``step(w, p, s)`` are pure, jit-able and vmap-able functions.

One step (dt from the config), in order:

1. ``mjx.fwd_position``: kinematics at the current qpos.
2. ground forces at the 8 sole points (``contact``), foot contact flags and events;
3. oscillator phases (eqs. 4, 6, 7), with the reset mode a runtime per-case value;
4. muscle activations (eq. 5), tensions (eqs. 1-2) and joint torques (eq. 3);
5. ``fwd_velocity`` / ``fwd_acceleration`` with the ground and muscle forces in ``qfrc_applied``
   and the push (if any) in ``xfrc_applied``; semi-implicit Euler (joint viscosity implicit);
6. outcome checks: fall / unstable / stall are latched; a finished case is frozen.

Time is the integer ``State.step``; t = step * dt.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from . import body, contact, controller, muscles, oscillators, reference
from .config import MUSCLES, RESET_MODES, WalkerConfig


class Outcome(enum.IntEnum):
    """Per-case result code, latched inside the jitted step."""

    WALKING = 0
    """Still going (at the end of a run: survived)."""
    FELL = 1
    """Hip below ``outcome.min_hip_height_m`` or |HAT pitch| above ``outcome.max_hat_pitch_rad``."""
    UNSTABLE = 2
    """Non-finite state or |qvel| above ``outcome.max_abs_qvel``: numerics, neither a fall nor survival."""
    STALLED = 3
    """Hip advanced less than ``outcome.stall_min_progress_m`` over a ``stall_window_s`` window."""


def reset_mode_code(name: str) -> int:
    """'none' -> 0, 'contact' -> 1, 'off' -> 2, 'both' -> 3 (bit 0: contact, bit 1: foot-off)."""
    if name not in RESET_MODES:
        raise ValueError(f"reset = {name!r}: must be one of {', '.join(RESET_MODES)}")
    return RESET_MODES.index(name)


def pytree_dataclass(cls):
    """Register a dataclass as a JAX pytree with every field a data leaf."""
    fields = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(cls, data_fields=fields, meta_fields=[])


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class WalkerParams:
    """Numeric parameters of one case (all arrays; batch any leaf to sweep it).

    Attributes (units; shapes without batch):
      f_max (N), l_bar (m), k_pe (N), c_pd (N s/m): (9,) muscle parameters (eq. 2).
      arms: (9, 3) moment-arm magnitudes (m) at hip, knee, ankle (eq. 1).
      theta_bar: (3,) neutral joint angles (rad).
      v_max: () maximum contractile velocity (m/s).
      kappa, sigma: () gains of eq. (5).
      omega (rad/s), k_delta (1/s), k_hat (1/s), phi_cont (rad), phi_off (rad): () eqs. (4), (6), (7).
      ref_coef: (2n+1, 3) Fourier coefficients of the reference angles (rad).
      ref_offset (rad), ref_scale, ref_shift (rad): (3,) per-joint reference transform.
      sole_points: (4, 3) contact points in the foot frame (m).
      kx, kz (N/m), cx, cz (N s/m): () ground coefficients per point.
      contact_on, contact_off: () foot-contact thresholds on vertical force (N).
      min_hip_height (m), max_hat_pitch (rad), max_abs_qvel: () outcome rules.
      stall_window: () int32 steps (0: off); stall_min_progress: () m.
      reset_mode: () int32, 0 none, 1 contact, 2 off, 3 both.
      reset_start: () int32 step from which the reset mode is active.
      push_force: () N, horizontal force on the HAT COM (+ forward);
      push_start, push_steps: () int32 window of the push, in steps.
      init_phase (rad), init_vx, init_vz (m/s), init_pitch (rad), init_height (m),
      init_jv_scale: () initial state (see ``init_state``).
    """

    f_max: Any
    l_bar: Any
    k_pe: Any
    c_pd: Any
    arms: Any
    theta_bar: Any
    v_max: Any
    kappa: Any
    sigma: Any
    omega: Any
    k_delta: Any
    k_hat: Any
    phi_cont: Any
    phi_off: Any
    ref_coef: Any
    ref_offset: Any
    ref_scale: Any
    ref_shift: Any
    sole_points: Any
    kx: Any
    cx: Any
    kz: Any
    cz: Any
    contact_on: Any
    contact_off: Any
    min_hip_height: Any
    max_hat_pitch: Any
    max_abs_qvel: Any
    stall_window: Any
    stall_min_progress: Any
    reset_mode: Any
    reset_start: Any
    push_force: Any
    push_start: Any
    push_steps: Any
    init_phase: Any
    init_vx: Any
    init_vz: Any
    init_pitch: Any
    init_height: Any
    init_jv_scale: Any

    def replace(self, **kw) -> "WalkerParams":
        return dataclasses.replace(self, **kw)


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """Dynamic state of one case.

    Attributes:
      data: MJX Data (qpos, qvel and derived quantities).
      step: () int32 step count (t = step * dt).
      phi, phi_hat: (2,) phases of the right and left leg (rad), eqs. (4), (6), (7).
      in_contact: (2,) bool foot contact (hysteresis on vertical force).
      touching: (2, 4) bool each sole point below ground.
      anchor: (2, 4) horizontal spring anchors (m).
      outcome: () int32 :class:`Outcome`; outcome_step: () int32 step at which it was set (-1: none).
      stall_x: () hip x at the start of the current stall window (m).
      n_touchdown, n_liftoff: (2,) int32 event counts; last_touchdown, last_liftoff: (2,) int32 steps
        of the latest events (-1: none).
      grf: (2, 2) last ground force per foot (x, z) (N); act: (2, 9) last activations.
    """

    data: Any
    step: Any
    phi: Any
    phi_hat: Any
    in_contact: Any
    touching: Any
    anchor: Any
    outcome: Any
    outcome_step: Any
    stall_x: Any
    n_touchdown: Any
    n_liftoff: Any
    last_touchdown: Any
    last_liftoff: Any
    grf: Any
    act: Any

    def replace(self, **kw) -> "State":
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass(frozen=True)
class Walker:
    """Static part of the model: MJX model, MuJoCo model, index, dt. Not a pytree (closed over)."""

    mj_model: mujoco.MjModel
    mjx_model: Any
    index: body.Index
    dt: float
    fixed_trunk: bool
    foot_dof_mask: np.ndarray
    """(2, nv) 1 where a dof moves the foot (its ancestors), for point Jacobians."""
    template: Any
    """An MJX Data at qpos0, the base for ``init_state``."""
    hat_length: float
    """HAT length (m), for the stick-figure points of recordings."""

    def __hash__(self) -> int:
        return id(self)


def make_walker(cfg: WalkerConfig, fixed_trunk: bool = False) -> Walker:
    """Build the static model for ``cfg`` (host side; run once, outside jit)."""
    mj, idx = body.build(cfg, fixed_trunk)
    m = mjx.put_model(mj)
    mask = np.zeros((2, mj.nv))
    for f, b in enumerate(idx.foot_body):
        anc = set()
        while b > 0:
            anc.add(b)
            b = int(mj.body_parentid[b])
        mask[f] = [1.0 if int(mj.dof_bodyid[v]) in anc else 0.0 for v in range(mj.nv)]
    return Walker(mj_model=mj, mjx_model=m, index=idx, dt=float(mj.opt.timestep), fixed_trunk=fixed_trunk,
                  foot_dof_mask=mask, template=mjx.make_data(m), hat_length=cfg.body.hat_length_m)


def params_from_config(cfg: WalkerConfig, reset: str = "none", reset_start_s: float = 0.0,
                       dtype=None, xp=jnp) -> WalkerParams:
    """Numeric parameters of one case from a validated config (``xp=np`` gives host arrays)."""
    native = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    dtype = dtype or native
    if jnp.dtype(dtype) != jnp.dtype(native):
        raise ValueError(f"dtype {jnp.dtype(dtype).name} with jax_enable_x64={jax.config.jax_enable_x64}: precision "
                         "is process-wide (the MJX model follows it); set jax_enable_x64 to choose float32/float64")
    mus = [cfg.muscle(n) for n in MUSCLES]
    ref = reference.reference_curves(cfg.reference)
    dt = cfg.sim.dt_s
    f = lambda v: xp.asarray(v, dtype)
    i = lambda v: xp.asarray(v, np.int32)
    j, g, o, c, ini = cfg.joints, cfg.ground, cfg.outcome, cfg.cpg, cfg.init
    return WalkerParams(
        f_max=f([m.f_max_N for m in mus]), l_bar=f([m.l_bar_m for m in mus]),
        k_pe=f([m.k_pe_N for m in mus]), c_pd=f([m.c_pd_Ns_m for m in mus]),
        arms=f([[m.arm_hip_m, m.arm_knee_m, m.arm_ankle_m] for m in mus]),
        theta_bar=f([j.neutral_hip_rad, j.neutral_knee_rad, j.neutral_ankle_rad]),
        v_max=f(cfg.muscles.v_max_m_s), kappa=f(cfg.controller.kappa), sigma=f(cfg.controller.sigma),
        omega=f(c.omega_rad_s), k_delta=f(c.k_delta), k_hat=f(c.k_hat), phi_cont=f(c.phi_cont_rad),
        phi_off=f(c.duty_factor * 2 * math.pi),
        ref_coef=f(ref.coef), ref_offset=f(ref.offset), ref_scale=f(ref.scale), ref_shift=f(ref.shift_rad),
        sole_points=f(body.sole_points_local(cfg)),
        kx=f(g.kx_N_m), cx=f(g.cx_Ns_m), kz=f(g.kz_N_m), cz=f(g.cz_Ns_m),
        contact_on=f(g.contact_on_N), contact_off=f(g.contact_off_N),
        min_hip_height=f(o.min_hip_height_m), max_hat_pitch=f(o.max_hat_pitch_rad),
        max_abs_qvel=f(o.max_abs_qvel), stall_window=i(round(o.stall_window_s / dt)),
        stall_min_progress=f(o.stall_min_progress_m),
        reset_mode=i(reset_mode_code(reset)), reset_start=i(round(reset_start_s / dt)),
        push_force=f(0.0), push_start=i(0), push_steps=i(0),
        init_phase=f(2 * math.pi * ini.phase_cycle), init_vx=f(ini.root_vx_m_s), init_vz=f(ini.root_vz_m_s),
        init_pitch=f(ini.hat_pitch_rad), init_height=f(ini.height_offset_m),
        init_jv_scale=f(ini.joint_velocity_scale),
    )


def reference_angles(p: WalkerParams, phi):
    """theta*(phi) and d theta*/d phi, (..., 3) each, for phases ``phi`` (...,)."""
    return reference.desired_angles(p.ref_coef, p.ref_offset, p.ref_scale, p.ref_shift, phi, xp=jnp)


def _sole_points_world(w: Walker, p: WalkerParams, d) -> jax.Array:
    """(2, 4, 3) world positions of the sole points."""
    fb = jnp.array(w.index.foot_body)
    pos, mat = d.xpos[fb], d.xmat[fb]
    return pos[:, None, :] + jnp.einsum("fij,pj->fpi", mat, p.sole_points)


def _point_jacobians(w: Walker, d, pts) -> jax.Array:
    """(2, 4, nv, 3) translational Jacobians of the sole points (as ``mjx.jac``, static masks)."""
    root = jnp.array(w.mj_model.body_rootid)[jnp.array(w.index.foot_body)]
    com = d.subtree_com[root]  # (2, 3)
    off = pts - com[:, None, :]  # (2, 4, 3)
    ang, lin = d.cdof[:, :3], d.cdof[:, 3:]  # (nv, 3)
    jacp = lin[None, None] + jnp.cross(ang[None, None], off[:, :, None, :])
    return jacp * jnp.asarray(w.foot_dof_mask, jacp.dtype)[:, None, :, None]


def init_state(w: Walker, p: WalkerParams) -> State:
    """Initial state: both legs on their reference posture and velocity, root placed on the ground.

    The right leg starts at phase ``init_phase``, the left half a cycle later. Joint velocities are
    ``init_jv_scale * omega * d theta*/d phi``. The root is placed so the lowest sole point is
    ``init_height`` above ground, with forward speed ``init_vx``, vertical speed ``init_vz`` and HAT
    pitch ``init_pitch``.
    """
    idx = w.index
    dt = p.f_max.dtype
    phi = jnp.stack([p.init_phase, p.init_phase + jnp.pi]) % oscillators.TWO_PI
    th, dth = reference_angles(p, phi)
    qpos = jnp.asarray(w.template.qpos, dt).at[jnp.array(idx.leg_qpos)].set(th.reshape(6))
    qvel = jnp.zeros_like(jnp.asarray(w.template.qvel, dt))
    qvel = qvel.at[jnp.array(idx.leg_dof)].set((p.init_jv_scale * p.omega * dth).reshape(6))
    d = w.template.replace(qpos=qpos, qvel=qvel)
    d = jax.tree_util.tree_map(lambda x: x.astype(dt) if jnp.issubdtype(x.dtype, jnp.floating) else x, d)
    if idx.has_root:
        qpos = qpos.at[idx.root_qpos[2]].set(p.init_pitch)
        d = mjx.kinematics(w.mjx_model, d.replace(qpos=qpos))
        zmin = _sole_points_world(w, p, d)[..., 2].min()
        qpos = qpos.at[idx.root_qpos[1]].set(p.init_height - zmin)
        qvel = qvel.at[idx.root_dof[0]].set(p.init_vx).at[idx.root_dof[1]].set(p.init_vz)
        d = d.replace(qpos=qpos, qvel=qvel)
    d = mjx.fwd_position(w.mjx_model, d)
    pts = _sole_points_world(w, p, d)
    i32 = lambda v: jnp.asarray(v, jnp.int32)
    return State(
        data=d, step=i32(0), phi=phi, phi_hat=phi,
        in_contact=jnp.zeros(2, bool), touching=jnp.zeros((2, 4), bool), anchor=pts[..., 0],
        outcome=i32(Outcome.WALKING), outcome_step=i32(-1),
        stall_x=(qpos[idx.root_qpos[0]] if idx.has_root else jnp.asarray(0.0, dt)),
        n_touchdown=jnp.zeros(2, jnp.int32), n_liftoff=jnp.zeros(2, jnp.int32),
        last_touchdown=jnp.full(2, -1, jnp.int32), last_liftoff=jnp.full(2, -1, jnp.int32),
        grf=jnp.zeros((2, 2), dt), act=jnp.zeros((2, 9), dt),
    )


def leg_angles(w: Walker, d) -> tuple[jax.Array, jax.Array]:
    """Joint angles and rates of both legs, (2, 3) each (right, left; hip, knee, ankle)."""
    qp = d.qpos[jnp.array(w.index.leg_qpos)].reshape(2, 3)
    qv = d.qvel[jnp.array(w.index.leg_dof)].reshape(2, 3)
    return qp, qv


def muscle_activity(p: WalkerParams, theta, theta_dot, phi):
    """Activations (eq. 5) and tensions (eq. 2) of both legs' muscles, (2, 9) each."""
    L = muscles.length(theta, p.l_bar, p.arms, p.theta_bar)
    L_dot = muscles.velocity(theta_dot, p.arms)
    th_star, _ = reference_angles(p, phi)
    L_star = controller.desired_length(th_star, p.l_bar, p.arms, p.theta_bar)
    a = controller.activation(L, L_dot, L_star, p.l_bar, p.kappa, p.sigma, p.v_max)
    F = muscles.force(a, L, L_dot, p.f_max, p.l_bar, p.k_pe, p.c_pd, p.v_max)
    return a, F


def step(w: Walker, p: WalkerParams, s: State) -> State:
    """Advance one case by one step of dt (see module docstring). Pure; jit- and vmap-able."""
    m, idx = w.mjx_model, w.index
    d = mjx.fwd_position(m, s.data)

    # Ground forces at the sole points (Sec. 2.1).
    pts = _sole_points_world(w, p, d)
    jac = _point_jacobians(w, d, pts)
    vel = jnp.einsum("fpvi,v->fpi", jac, d.qvel)
    fx, fz, anchor, touching = contact.point_forces(pts[..., 0], pts[..., 2], vel[..., 0], vel[..., 2],
                                                    s.anchor, s.touching, p.kx, p.cx, p.kz, p.cz)
    force = jnp.stack([fx, jnp.zeros_like(fx), fz], axis=-1)
    qfrc = jnp.einsum("fpvi,fpi->v", jac, force)
    foot_fz = fz.sum(-1)
    in_contact, touchdown, liftoff = contact.foot_contact(foot_fz, s.in_contact, p.contact_on, p.contact_off)

    # Rhythm generator (eqs. 4, 6, 7); the reset mode is data, not a Python branch.
    active = s.step >= p.reset_start
    reset_contact = active & ((p.reset_mode & 1) != 0)
    reset_off = active & ((p.reset_mode & 2) != 0)
    phi, phi_hat = oscillators.step(s.phi, s.phi_hat, touchdown, liftoff, reset_contact, reset_off,
                                    p.omega, p.k_delta, p.k_hat, p.phi_cont, p.phi_off, w.dt)

    # Pattern formation and muscles (eqs. 1-3, 5), driven by the phases at the start of the step.
    theta, theta_dot = leg_angles(w, d)
    act, F = muscle_activity(p, theta, theta_dot, s.phi)
    tau = muscles.joint_torque(F, p.arms)
    qfrc = qfrc.at[jnp.array(idx.leg_dof)].add(tau.reshape(6))

    xfrc = d.xfrc_applied
    if idx.has_root:
        on = (s.step >= p.push_start) & (s.step < p.push_start + p.push_steps)
        xfrc = xfrc.at[idx.hat_body, 0].set(jnp.where(on, p.push_force, 0.0))

    d = d.replace(qfrc_applied=qfrc, xfrc_applied=xfrc)
    d = mjx.fwd_velocity(m, d)
    d = mjx.fwd_acceleration(m, d)
    d = d.replace(qacc=d.qacc_smooth)
    d = mjx.euler(m, d)

    n = s.step + 1
    outcome = jnp.asarray(Outcome.WALKING, jnp.int32)
    finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
    unstable = ~finite | jnp.any(jnp.abs(d.qvel) > p.max_abs_qvel)
    stall_x = s.stall_x
    if idx.has_root:
        x, hip_z, pitch = d.qpos[idx.root_qpos[0]], d.qpos[idx.root_qpos[1]], d.qpos[idx.root_qpos[2]]
        fell = (hip_z < p.min_hip_height) | (jnp.abs(pitch) > p.max_hat_pitch)
        window_end = (p.stall_window > 0) & (n % jnp.maximum(p.stall_window, 1) == 0)
        stalled = window_end & (x - s.stall_x < p.stall_min_progress)
        stall_x = jnp.where(window_end, x, s.stall_x)
        outcome = jnp.where(stalled, Outcome.STALLED, outcome)
        outcome = jnp.where(fell, Outcome.FELL, outcome)
    outcome = jnp.where(unstable, Outcome.UNSTABLE, outcome).astype(jnp.int32)

    grf = jnp.stack([fx.sum(-1), foot_fz], axis=-1)
    new = State(
        data=d, step=n, phi=phi, phi_hat=phi_hat, in_contact=in_contact, touching=touching, anchor=anchor,
        outcome=outcome, outcome_step=jnp.where(outcome != Outcome.WALKING, n, -1).astype(jnp.int32),
        stall_x=stall_x,
        n_touchdown=s.n_touchdown + touchdown, n_liftoff=s.n_liftoff + liftoff,
        last_touchdown=jnp.where(touchdown, s.step, s.last_touchdown),
        last_liftoff=jnp.where(liftoff, s.step, s.last_liftoff),
        grf=grf.astype(s.grf.dtype), act=act.astype(s.act.dtype),
    )
    # A finished case is frozen at its last valid state (its outcome latched).
    done = s.outcome != Outcome.WALKING
    return jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), s, new)


def with_reset(p: WalkerParams, reset: str | int, start_step: int) -> WalkerParams:
    """Same case with a reset mode switched on from ``start_step``."""
    code = reset_mode_code(reset) if isinstance(reset, str) else int(reset)
    return p.replace(reset_mode=jnp.asarray(code, jnp.int32), reset_start=jnp.asarray(start_step, jnp.int32))
