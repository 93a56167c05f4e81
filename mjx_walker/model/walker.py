"""Building a walker: the static model (host side), a case's numeric parameters and its initial state.

``make_walker(cfg)`` compiles the MJCF (``body``) into the static part, :class:`Walker`: the MJX model,
name-resolved indices and masks, a template ``mjx.Data`` and the compiled history length.
``params_from_config(cfg, ...)`` gives the numeric part, a :class:`~mjx_walker.state.WalkerParams`
pytree that can be batched over cases; ``init_state(w, p)`` the initial :class:`~mjx_walker.state.State`.
The geometry helpers (sole points, point Jacobians, stick-figure points) work on an ``mjx.Data``
after ``mjx.kinematics``/``com_pos``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_walker.model import body
from mjx_walker.model import contact
from mjx_walker.model import controller
from mjx_walker.model import muscles
from mjx_walker.model import oscillators
from mjx_walker.model import planar
from mjx_walker.model import reference
from mjx_walker.model._mjx import mjx
from mjx_walker.model._xp import namespace, usum
from mjx_walker.config.walker_config import LOOP_OF, MUSCLES, ConfigError, WalkerConfig, steps_of
from mjx_walker.model.state import NO_STEP, TALLY_CONTACTS, TALLY_RECENT, History, Outcome, State, Tally, WalkerParams, reset_mode_code

NEVER = 2 ** 31 - 1
"""``stop_step`` of a case with no end of its own (the rollout's length ends it)."""


@dataclasses.dataclass(frozen=True)
class Walker:
    """Static part of the model: MJX model, MuJoCo model, indices, dt. Not a pytree (closed over)."""

    mj_model: mujoco.MjModel
    mjx_model: Any
    index: body.Index
    dt: float
    fixed_trunk: bool
    foot_dof_mask: np.ndarray
    """(2, nv) 1 where a dof moves the foot (its ancestors), for point Jacobians."""
    hat_dof_mask: np.ndarray
    """(nv,) 1 where a dof moves the HAT (the root dofs), for the push."""
    template: Any
    """An MJX Data at qpos0: every step rebuilds its Data from this and the state's qpos/qvel."""
    hat_length: float
    """HAT length (m), for the stick-figure points of recordings."""
    history: int
    """Compiled delay history in steps (``delays.buffer_ms``; 0: no delay buffers)."""
    key: tuple
    """The config sections this model was built from (``body.model_key``)."""
    implicit_contact: bool = False
    """Ground dampers implicit in the Euler step (``sim.contact_damping = "implicit"``)."""
    planar: planar.Tree | None = None
    """The closed-form planar dynamics (``sim.dynamics = "planar"``); None: MJX's."""
    backend: str = "xla"
    """How the engine runs a chunk of steps (``sim.backend``): 'xla' or 'pallas' (``engine.kernel``)."""

    def __hash__(self) -> int:
        return id(self)

    def __eq__(self, other) -> bool:
        return self is other


def _ancestor_mask(mj: mujoco.MjModel, b: int) -> np.ndarray:
    anc = set()
    while b > 0:
        anc.add(b)
        b = int(mj.body_parentid[b])
    return np.array([1.0 if int(mj.dof_bodyid[v]) in anc else 0.0 for v in range(mj.nv)])


def make_walker(cfg: WalkerConfig, fixed_trunk: bool = False) -> Walker:
    """Build the static model for ``cfg`` (host side; run once, outside jit)."""
    mj, idx = body.build(cfg, fixed_trunk)
    # In a jax.distributed job MJX's default device, jax.devices()[0], is process 0's: each process puts
    # the model on its own first local device (one process: the same device, left to MJX's default).
    dev = {"device": jax.local_devices()[0]} if jax.process_count() > 1 else {}
    m = mjx.put_model(mj, **dev)
    mask = np.stack([_ancestor_mask(mj, b) for b in idx.foot_body])
    hat_mask = _ancestor_mask(mj, idx.hat_body)
    hist = steps_of("delays.buffer_ms", cfg.delays.buffer_ms / 1000.0, cfg.sim.dt_s)
    if not np.all(np.isin(mj.jnt_type, (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE))):
        raise ConfigError("the model has a free or ball joint: walker.advance assumes hinges and slides")
    return Walker(mj_model=mj, mjx_model=m, index=idx, dt=float(mj.opt.timestep), fixed_trunk=fixed_trunk,
                  foot_dof_mask=mask, hat_dof_mask=hat_mask, template=mjx.make_data(m, **dev),
                  hat_length=cfg.body.hat_length_m, history=hist, key=body.model_key(cfg),
                  implicit_contact=cfg.sim.contact_damping == "implicit",
                  planar=planar.tree(mj) if cfg.sim.dynamics == "planar" else None, backend=backend_of(cfg))


def backend_of(cfg: WalkerConfig) -> str:
    """The chunk backend that ``sim.backend`` names here: 'auto' is 'pallas' on a GPU, 'xla' elsewhere."""
    if cfg.sim.backend == "auto":
        return "pallas" if jax.default_backend() == "gpu" else "xla"
    return cfg.sim.backend


def native_dtype():
    return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32


def params_from_config(cfg: WalkerConfig, reset: str = "none", reset_start_s: float = 0.0,
                       stop_s: float | None = None, dtype=None, xp=jnp) -> WalkerParams:
    """Numeric parameters of one case from a validated config (``xp=np`` gives host arrays).

    ``reset`` is switched on at ``reset_start_s``; the case ends at ``stop_s`` (None: the rollout's
    length ends it). The push comes from ``cfg.push``.
    """
    dtype = _params_dtype(dtype)
    vals = _param_values(cfg, reset, reset_start_s, stop_s)
    return WalkerParams(**{k: xp.asarray(v, np.int32 if k in _INT_PARAMS else dtype) for k, v in vals.items()})


def params_from_configs(cfgs: list, resets: list[str], reset_start_s: list[float], stop_s: list,
                        dtype=None) -> WalkerParams:
    """:func:`params_from_config` of many cases as one host batch (case axis first): each leaf made once from
    every case's values, not one small array a leaf and case stacked afterwards (a calibration's generation
    makes 512 candidates' parameters)."""
    dtype = _params_dtype(dtype)
    rows = [_param_values(c, r, a, b) for c, r, a, b in zip(cfgs, resets, reset_start_s, stop_s, strict=True)]
    if not rows:
        raise ValueError("params_from_configs: no configs")
    return WalkerParams(**{k: np.asarray([r[k] for r in rows], np.int32 if k in _INT_PARAMS else dtype)
                           for k in rows[0]})


def _params_dtype(dtype) -> np.dtype:
    native = native_dtype()
    dtype = dtype or native
    if jnp.dtype(dtype) != jnp.dtype(native):
        raise ValueError(f"dtype {jnp.dtype(dtype).name} with jax_enable_x64={jax.config.jax_enable_x64}: precision "
                         "is process-wide (the MJX model follows it); set jax_enable_x64 to choose float32/float64")
    return np.dtype(dtype)  # (a numpy dtype: jax's scalar types are hashed in every asarray, 60 a case)


_INT_PARAMS = frozenset({"min_swing", "stall_window", "stop_step", "orbit_strides", "orbit_lag", "reset_mode",
                         "reset_start", "push_start", "push_steps", "push_trigger", "push_delay", "delay_prop",
                         "delay_contact", "delay_motor", "delay_start"})
"""The integer leaves of :class:`WalkerParams` (steps, counts, codes); every other leaf is a float."""


def _param_values(cfg: WalkerConfig, reset: str, reset_start_s: float, stop_s: float | None) -> dict:
    """Every :class:`WalkerParams` leaf of one case as plain values (numbers, lists, host arrays), by field."""
    mus = [cfg.muscle(n) for n in MUSCLES]
    ref = reference.reference_curves(cfg.reference)
    dt = cfg.sim.dt_s
    j, g, o, c, ini, pu, de, ac = (cfg.joints, cfg.ground, cfg.outcome, cfg.cpg, cfg.init, cfg.push, cfg.delays,
                                  cfg.activation)
    ms = lambda key, v: steps_of(key, v / 1000.0, dt)
    nq = len(body.ROOT_JOINTS) + len(body.LEG_JOINTS)
    return dict(
        f_max=[m.f_max_N for m in mus], l_bar=[m.l_bar_m for m in mus],
        k_pe=[m.k_pe_N for m in mus], c_pd=[m.c_pd_Ns_m for m in mus],
        arms=[[m.arm_hip_m, m.arm_knee_m, m.arm_ankle_m] for m in mus],
        theta_bar=[j.neutral_hip_rad, j.neutral_knee_rad, j.neutral_ankle_rad],
        v_max=cfg.muscles.v_max_m_s, kappa=cfg.controller.kappa, sigma=cfg.controller.sigma,
        omega=c.omega_rad_s, k_delta=c.k_delta, k_hat=c.k_hat, phi_cont=c.phi_cont_rad,
        phi_off=c.duty_factor * 2 * math.pi,
        ref_coef=ref.coef, ref_offset=ref.offset, ref_scale=ref.scale, ref_shift=ref.shift_rad,
        sole_points=body.sole_points_local(cfg),
        kx=g.kx_N_m, cx=g.cx_Ns_m, kz=g.kz_N_m, cz=g.cz_Ns_m,
        mu=g.mu, mu_static=g.mu_static, mu_sliding=g.mu_sliding,
        contact_on=g.contact_on_N, contact_off=g.contact_off_N,
        min_swing=steps_of("ground.min_swing_s", g.min_swing_s, dt),
        min_hip_height=o.min_hip_height_m, max_hat_pitch=o.max_hat_pitch_rad,
        max_abs_qvel=o.max_abs_qvel, stall_window=steps_of("outcome.stall_window_s", o.stall_window_s, dt),
        stall_min_progress=o.stall_min_progress_m,
        stop_step=NEVER if stop_s is None else steps_of("stop", stop_s, dt),
        orbit_q=np.zeros((3, nq)),  # 3 x nq of the free walker
        orbit_v=np.zeros((3, nq)), orbit_phi=np.zeros((3, 2)),
        orbit_scale=[0.01, 0.1, 0.01], orbit_strides=0, orbit_lag=0,
        reset_mode=reset_mode_code(reset), reset_start=steps_of("reset start", reset_start_s, dt),
        push_force=pu.force_N, push_start=steps_of("push.onset_s", pu.onset_s, dt),
        push_steps=steps_of("push.duration_s", pu.duration_s, dt), push_trigger=-1, push_delay=0,
        delay_prop=[ms(f"delays.{LOOP_OF[m]}_loop_ms", de.proprioceptive_ms + getattr(de, f"{LOOP_OF[m]}_loop_ms"))
                    for m in MUSCLES],
        delay_contact=ms("delays.contact_ms", de.contact_ms), delay_motor=ms("delays.motor_ms", de.motor_ms),
        delay_start=0,
        act_dynamics=1.0 if ac.dynamics else 0.0, tau_rise=ac.tau_rise_ms / 1000.0,
        tau_fall=ac.tau_fall_ms / 1000.0,
        ff_coef=feedforward_coef(cfg.feedforward), ff_share=cfg.feedforward.share,
        trunk=[cfg.trunk.kp, cfg.trunk.kd, cfg.trunk.pitch_ref_rad] if cfg.trunk.feedback else np.zeros(0),
        init_phase=2 * math.pi * ini.phase_cycle, init_vx=ini.root_vx_m_s, init_vz=ini.root_vz_m_s,
        init_pitch=ini.hat_pitch_rad, init_height=ini.height_offset_m,
        init_jv_scale=ini.joint_velocity_scale,
    )


def feedforward_coef(ff) -> np.ndarray:
    """The (2H+1, 9) coefficient array of ``[feedforward]`` (muscles in ``MUSCLES`` order); H = 0: (1, 9) zeros."""
    if not ff.harmonics:
        return np.zeros((1, len(MUSCLES)))
    return np.array([getattr(ff, m) for m in MUSCLES], dtype=float).T


def with_reset(p: WalkerParams, reset: str | int, start_step: int) -> WalkerParams:
    """Same case with a reset mode switched on from ``start_step``."""
    code = reset_mode_code(reset) if isinstance(reset, str) else int(reset)
    return p.replace(reset_mode=jnp.asarray(code, jnp.int32), reset_start=jnp.asarray(start_step, jnp.int32))


# ------------------------------------------------------------------------------------------------
# geometry (on an mjx.Data after kinematics / com_pos)
# ------------------------------------------------------------------------------------------------

def take(x, idx: tuple[int, ...]):
    """``x[idx]`` along the first axis for static indices, as a slice where they are contiguous (a gather
    would launch a kernel of its own on a GPU) or a stack of static slices."""
    idx = tuple(int(i) for i in idx)
    if not idx or min(idx) < 0:
        raise ValueError(f"take: indices must be non-negative and not empty, got {idx}")
    if idx == tuple(range(idx[0], idx[0] + len(idx))):
        return x[idx[0]:idx[0] + len(idx)]
    return jnp.stack([x[i] for i in idx])


def put_add(x, idx: tuple[int, ...], v):
    """``x.at[idx].add(v)`` for a vector ``x`` and static distinct indices, without a scatter."""
    pos = {int(i): k for k, i in enumerate(idx)}
    if len(pos) != len(idx) or min(pos) < 0:
        raise ValueError(f"put_add: indices must be distinct and non-negative, got {tuple(idx)}")
    return jnp.stack([x[i] + v[pos[i]] if i in pos else x[i] for i in range(x.shape[0])])


def kinematics(w: Walker, qpos, qvel):
    """Body poses at ``qpos`` (``xpos``, ``xmat``, ``xipos``): an ``mjx.Data`` after ``mjx.kinematics``,
    or with ``sim.dynamics = "planar"`` a ``planar.Kin`` (the same poses in closed form; what else it
    computes is unused here and dropped by XLA)."""
    if w.planar is not None:
        return planar.position(w.planar, qpos, qvel)
    return mjx.kinematics(w.mjx_model, data_of(w, qpos, qvel))


def data_of(w: Walker, qpos, qvel):
    """An ``mjx.Data`` holding ``qpos``/``qvel``, every derived field still to be computed."""
    return w.template.replace(qpos=qpos, qvel=qvel)


def full_mass(w: Walker, d) -> jax.Array:
    """(nv, nv) dense joint-space inertia M (needs ``mjx.crb``; either storage of ``sim.jacobian``), or a
    ``planar.Kin``'s."""
    if isinstance(d, planar.Kin):
        return d.mass
    return mjx.full_m(w.mjx_model, d)


def advance(w: Walker, d, qacc):
    """Semi-implicit Euler update of qvel then qpos, as MuJoCo's for this model's joints (all hinges and
    slides, so nq = nv and qpos advances by dt qvel; checked at build)."""
    qvel = d.qvel + w.dt * qacc
    return d.replace(qvel=qvel, qpos=d.qpos + w.dt * qvel)


def sole_points_world(w: Walker, p: WalkerParams, d) -> jax.Array:
    """(2, 4, 3) world positions of the sole points (needs kinematics)."""
    fb = w.index.foot_body
    pos, mat = take(d.xpos, fb), take(d.xmat, fb)
    return pos[:, None, :] + usum(mat[:, None, :, :] * p.sole_points[None, :, None, :], -1)


def point_jacobian(w: Walker, d, pts, mask) -> jax.Array:
    """Translational Jacobians (..., nv, 3) of world points ``pts`` (..., 3) fixed to a body whose
    ancestor dofs are ``mask`` (..., nv) (as ``mjx.jac``, with static masks; needs com_pos), from an
    ``mjx.Data`` or a ``planar.Kin``."""
    if isinstance(d, planar.Kin):
        return planar.point_jacobian(w.planar, d, pts, mask)
    com = d.subtree_com[w.mj_model.body_rootid[w.index.hat_body]]  # every body hangs from the one root
    off = pts - com
    ang, lin = d.cdof[:, :3], d.cdof[:, 3:]  # (nv, 3)
    jacp = lin + jnp.cross(ang, off[..., None, :])
    return jacp * jnp.asarray(mask, jacp.dtype)[..., None]


def sole_jacobians(w: Walker, d, pts) -> jax.Array:
    """(2, 4, nv, 3) translational Jacobians of the sole points."""
    mask = jnp.broadcast_to(jnp.asarray(w.foot_dof_mask)[:, None, :], pts.shape[:2] + (w.mj_model.nv,))
    return point_jacobian(w, d, pts, mask)


def leg_angles(w: Walker, qpos, qvel) -> tuple[jax.Array, jax.Array]:
    """Joint angles and rates of both legs, (2, 3) each (right, left; hip, knee, ankle)."""
    qp = take(qpos, w.index.leg_qpos).reshape(2, 3)
    qv = take(qvel, w.index.leg_dof).reshape(2, 3)
    return qp, qv


POINTS = ("hat_top", "hip", "knee_r", "ankle_r", "heel_r", "toe_r", "knee_l", "ankle_l", "heel_l", "toe_l")
"""Stick-figure points of a recording, in the order of :func:`stick_points`."""


def stick_points(w: Walker, p: WalkerParams, qpos) -> jax.Array:
    """(10, 3) world positions of :data:`POINTS` at ``qpos``."""
    d = kinematics(w, qpos, jnp.zeros_like(jnp.asarray(w.template.qvel, qpos.dtype)))
    idx = w.index
    hip = d.xpos[idx.hat_body]
    top = hip + d.xmat[idx.hat_body] @ jnp.array([0.0, 0.0, w.hat_length], hip.dtype)
    sole = sole_points_world(w, p, d)
    out = [top, hip]
    for leg in range(2):
        out += [d.xpos[idx.shank_body[leg]], d.xpos[idx.foot_body[leg]], sole[leg, 0], sole[leg, 3]]
    return jnp.stack(out)


def reference_angles(p: WalkerParams, phi):
    """theta*(phi) and d theta*/d phi, (..., 3) each, for phases ``phi`` (...,)."""
    return reference.desired_angles(p.ref_coef, p.ref_offset, p.ref_scale, p.ref_shift, phi,
                                    xp=namespace(phi, p.ref_coef))


def muscle_state(p: WalkerParams, theta, theta_dot):
    """Muscle lengths and lengthening rates of both legs (eq. 1), (2, 9) each."""
    return muscles.length(theta, p.l_bar, p.arms, p.theta_bar), muscles.velocity(theta_dot, p.arms)


def excitation(p: WalkerParams, L, L_dot, phi, trunk=None):
    """Eq. (5) for both legs from (possibly delayed) muscle lengths and rates, (2, 9) in [0, 1]; with a
    feedforward pattern (``p.ff_coef`` longer than one row, a static shape) blended with it
    (``controller.command``); ``trunk`` (2, 9): the (delayed) trunk-pitch term added before the clip."""
    th_star, _ = reference_angles(p, phi)
    L_star = controller.desired_length(th_star, p.l_bar, p.arms, p.theta_bar)
    if p.ff_coef.shape[-2] == 1 and trunk is None:  # the paper's eq. (5), the same operations as always
        return controller.activation(L, L_dot, L_star, p.l_bar, p.kappa, p.sigma, p.v_max)
    fb = controller.feedback(L, L_dot, L_star, p.l_bar, p.kappa, p.sigma, p.v_max)
    ff, share = (0.0, 1.0) if p.ff_coef.shape[-2] == 1 else (controller.feedforward(p.ff_coef, phi), p.ff_share)
    return controller.command(fb, ff, share, 0.0 if trunk is None else trunk)


def prop_signal(L, L_dot, trunk):
    """The signal the proprioceptive delay buffer holds (``History.prop``): lengths and rates, (2, 2, 9), and
    with the trunk-pitch term (``trunk`` not None) that term as a third row, (3, 2, 9), so each muscle gets
    it through its loop's delay."""
    return jnp.stack([L, L_dot] if trunk is None else [L, L_dot, trunk])


def trunk_term(w: Walker, p: WalkerParams, qpos, qvel, in_contact):
    """The trunk-pitch term (2, 9) now (``controller.trunk``), or None where it is not compiled in
    (``trunk.feedback`` off, or a walker without a free HAT)."""
    if p.trunk.shape[-1] == 0 or not w.index.has_root:
        return None
    r = w.index.root_qpos[2], w.index.root_dof[2]
    return controller.trunk(qpos[r[0]], qvel[r[1]], in_contact, p.trunk)


# ------------------------------------------------------------------------------------------------
# initial state
# ------------------------------------------------------------------------------------------------

def init_state(w: Walker, p: WalkerParams) -> State:
    """Initial state: both legs on their reference posture and velocity, root placed on the ground.

    The right leg starts at phase ``init_phase``, the left half a cycle later. Joint velocities are
    ``init_jv_scale * omega * d theta*/d phi``. The root is placed so the lowest sole point is
    ``init_height`` above ground, with forward speed ``init_vx``, vertical speed ``init_vz`` and HAT
    pitch ``init_pitch``. Delay histories start filled with the initial signals.
    """
    idx = w.index
    dt = p.f_max.dtype
    phi = jnp.stack([p.init_phase, p.init_phase + jnp.pi]) % oscillators.TWO_PI
    th, dth = reference_angles(p, phi)
    qpos = jnp.asarray(w.template.qpos, dt).at[jnp.array(idx.leg_qpos)].set(th.reshape(6))
    qvel = jnp.zeros_like(jnp.asarray(w.template.qvel, dt))
    qvel = qvel.at[jnp.array(idx.leg_dof)].set((p.init_jv_scale * p.omega * dth).reshape(6))
    if idx.has_root:
        qpos = qpos.at[idx.root_qpos[2]].set(p.init_pitch)
        d = kinematics(w, qpos, qvel)
        zmin = sole_points_world(w, p, d)[..., 2].min()
        qpos = qpos.at[idx.root_qpos[1]].set(p.init_height - zmin)
        qvel = qvel.at[idx.root_dof[0]].set(p.init_vx).at[idx.root_dof[1]].set(p.init_vz)
    d = kinematics(w, qpos, qvel)
    pts = sole_points_world(w, p, d)
    theta, theta_dot = leg_angles(w, qpos, qvel)
    L, L_dot = muscle_state(p, theta, theta_dot)
    tr = trunk_term(w, p, qpos, qvel, jnp.zeros(2, bool))  # no foot in contact yet: zeros
    u = excitation(p, L, L_dot, phi, tr)
    i32 = lambda v: jnp.asarray(v, jnp.int32)
    H = w.history + 1 if w.history else 0
    sig = prop_signal(L, L_dot, tr)
    history = History(prop=jnp.broadcast_to(sig, (H,) + sig.shape).astype(dt),
                      events=jnp.zeros((H, 2, 2), bool), motor=jnp.broadcast_to(u, (H, 2, 9)).astype(dt))
    tally = Tally(min_hat_z=jnp.asarray(jnp.inf, dt), hc_after=jnp.full(TALLY_CONTACTS, -1, jnp.int32),
                  n_hc_after=i32(0), hc_recent=jnp.full(TALLY_RECENT, NO_STEP, jnp.int32))
    return State(
        qpos=qpos, qvel=qvel, step=i32(0), phi=phi, phi_hat=phi,
        in_contact=jnp.zeros(2, bool), touching=jnp.zeros((2, 4), bool), anchor=pts[..., 0],
        sliding=jnp.zeros((2, 4), contact.SLIDING_DTYPE),
        outcome=i32(Outcome.WALKING), outcome_step=i32(-1),
        stall_x=(qpos[idx.root_qpos[0]] if idx.has_root else jnp.asarray(0.0, dt)),
        n_touchdown=jnp.zeros(2, jnp.int32), n_liftoff=jnp.zeros(2, jnp.int32),
        last_touchdown=jnp.full(2, -1, jnp.int32), last_liftoff=jnp.full(2, -1, jnp.int32),
        n_hc=jnp.zeros(2, jnp.int32), last_hc=jnp.full(2, -1, jnp.int32),
        grf=jnp.zeros((2, 2), dt), act=jnp.zeros((2, 9), dt), push_at=i32(-1), on_orbit=i32(0),
        accepted=jnp.asarray(False), tally=tally, history=history,
    )


def restart(s: State) -> State:
    """A copy of state ``s`` whose per-case summaries start afresh (the tally only; the physical
    state, phases, contact bookkeeping, event counters and delay histories carry on)."""
    t = s.tally
    xp = namespace(s.push_at)  # host arrays stay on the host (a 16,000-case batch)
    return s.replace(push_at=xp.full_like(s.push_at, -1), on_orbit=xp.zeros_like(s.on_orbit),
                     accepted=xp.zeros_like(s.accepted),
                     tally=t.replace(min_hat_z=xp.full_like(t.min_hat_z, np.inf), hc_after=xp.full_like(t.hc_after, -1),
                                     n_hc_after=xp.zeros_like(t.n_hc_after)))
