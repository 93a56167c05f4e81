"""What users would run instead: the same model and controller stepped by MuJoCo C, the controller in numpy.

One case per process: ``mujoco.mj_step1`` (positions and velocities), then the same ground, rhythm,
muscle and push stages as :mod:`mjx_walker.step` -- the same equation functions, called on numpy
arrays -- written to ``qfrc_applied``, then ``mujoco.mj_step2`` (MuJoCo's Euler with implicit joint
viscosity, as MJX). Same dt, same ground model, same outcome rules; no delays or activation dynamics
(the benchmark's walker has none). :func:`throughput` runs one case per process on all cores.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import time

import mujoco
import numpy as np

from mjx_walker.model import body
from mjx_walker.model import contact
from mjx_walker.model import controller
from mjx_walker.model import muscles
from mjx_walker.model import oscillators
from mjx_walker.model import outcome
from mjx_walker.model import reference
from mjx_walker.config.walker_config import WalkerConfig
from mjx_walker.model.state import Outcome


@dataclasses.dataclass
class CCase:
    """One case in MuJoCo C: the model, its data and the controller state (numpy)."""

    cfg: WalkerConfig
    p: object  # WalkerParams of numpy arrays (one case)
    m: mujoco.MjModel
    d: mujoco.MjData
    idx: body.Index
    step: int
    phi: np.ndarray
    phi_hat: np.ndarray
    in_contact: np.ndarray
    touching: np.ndarray
    anchor: np.ndarray
    sliding: np.ndarray
    stall_x: float
    last_liftoff: np.ndarray
    last_hc: np.ndarray
    outcome: int = Outcome.WALKING
    outcome_step: int = -1
    push_at: int = -1
    n_hc: int = 0


def refuse_unsupported(p) -> None:
    """ValueError where a case needs what the MuJoCo C baselines do not model: delays, activation dynamics,
    a feedforward pattern (``[feedforward]``: they run eq. 5 alone), the trunk-pitch term (``[trunk]``)."""
    if np.any(np.asarray(p.delay_prop)) or int(p.delay_contact) or int(p.delay_motor) or float(p.act_dynamics):
        raise ValueError("the MuJoCo C baseline has no delays or activation dynamics")
    if np.shape(p.ff_coef)[-2] > 1:
        raise ValueError("the MuJoCo C baseline has no feedforward pattern (feedforward.harmonics must be 0)")
    if np.shape(p.trunk)[-1]:
        raise ValueError("the MuJoCo C baseline has no trunk-pitch feedback (trunk.feedback must be false)")


def from_state(cfg: WalkerConfig, p, s) -> CCase:
    """A C case at the state ``s`` of one MJX case (numpy arrays; e.g. a sweep's steady state)."""
    refuse_unsupported(p)
    m, idx = body.build(cfg)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(s.qpos, np.float64)
    d.qvel[:] = np.asarray(s.qvel, np.float64)
    f64 = lambda x: np.array(x, np.float64)
    return CCase(cfg=cfg, p=p, m=m, d=d, idx=idx, step=int(s.step), phi=f64(s.phi), phi_hat=f64(s.phi_hat),
                 in_contact=np.array(s.in_contact, bool), touching=np.array(s.touching, bool), anchor=f64(s.anchor),
                 sliding=np.array(s.sliding, contact.SLIDING_DTYPE),
                 stall_x=float(s.stall_x), last_liftoff=np.array(s.last_liftoff, np.int64),
                 last_hc=np.array(s.last_hc, np.int64), push_at=int(s.push_at))


class _W:  # what outcome.check needs of a walker
    def __init__(self, idx):
        self.index = idx


def step(c: CCase) -> None:
    """One dt of one case (the order of :func:`mjx_walker.step.step`)."""
    if c.outcome != Outcome.WALKING or c.step >= int(c.p.stop_step):
        return
    m, d, idx, p = c.m, c.d, c.idx, c.p
    mujoco.mj_step1(m, d)
    nv = m.nv
    qvel = d.qvel.copy()
    qfrc = np.zeros(nv)
    jacp = np.zeros((3, nv))
    fx = np.zeros((2, 4))
    fz = np.zeros((2, 4))
    sole = np.asarray(p.sole_points, np.float64)
    pts = np.zeros((2, 4, 3))
    jacs = np.zeros((2, 4, 3, nv))
    for f, b in enumerate(idx.foot_body):
        R = d.xmat[b].reshape(3, 3)
        for k in range(4):
            pts[f, k] = d.xpos[b] + R @ sole[k]
            mujoco.mj_jac(m, d, jacp, None, pts[f, k], b)
            jacs[f, k] = jacp
    vel = np.einsum("fpiv,v->fpi", jacs, qvel)
    fx, fz, anchor, touching, sliding, _ = contact.ground_forces(
        pts[..., 0], pts[..., 2], vel[..., 0], vel[..., 2], c.anchor, c.touching, c.sliding, float(p.kx), float(p.cx),
        float(p.kz), float(p.cz), float(p.mu), float(p.mu_static), float(p.mu_sliding))
    qfrc += np.einsum("fpiv,fpi->v", jacs, np.stack([fx, np.zeros_like(fx), fz], -1))
    in_contact, td, lo = contact.foot_contact(fz.sum(-1), c.in_contact, float(p.contact_on), float(p.contact_off))
    hc = contact.heel_contact(td, c.last_liftoff, c.step, int(p.min_swing))
    on = c.step >= int(p.reset_start)
    mode = int(p.reset_mode)
    phi, phi_hat = oscillators.step(c.phi, c.phi_hat, td, lo, on and bool(mode & 1), on and bool(mode & 2),
                                    float(p.omega), float(p.k_delta), float(p.k_hat), float(p.phi_cont),
                                    float(p.phi_off), m.opt.timestep)
    theta = d.qpos[list(idx.leg_qpos)].reshape(2, 3)
    theta_dot = d.qvel[list(idx.leg_dof)].reshape(2, 3)
    L = muscles.length(theta, p.l_bar, p.arms, p.theta_bar)
    L_dot = muscles.velocity(theta_dot, p.arms)
    th_star, _ = reference.desired_angles(p.ref_coef, p.ref_offset, p.ref_scale, p.ref_shift, c.phi)
    a = controller.activation(L, L_dot, controller.desired_length(th_star, p.l_bar, p.arms, p.theta_bar), p.l_bar,
                              float(p.kappa), float(p.sigma), float(p.v_max))
    F = muscles.force(a, L, L_dot, p.f_max, p.l_bar, p.k_pe, p.c_pd, float(p.v_max))
    qfrc[list(idx.leg_dof)] += muscles.joint_torque(F, p.arms).reshape(6)
    t0 = c.push_at if int(p.push_trigger) >= 0 else int(p.push_start)
    if t0 >= 0 and t0 <= c.step < t0 + int(p.push_steps):
        mujoco.mj_jac(m, d, jacp, None, d.xipos[idx.hat_body], idx.hat_body)
        qfrc += jacp[0] * float(p.push_force)
    d.qfrc_applied[:] = qfrc
    mujoco.mj_step2(m, d)
    if int(p.push_trigger) >= 0 and c.push_at < 0 and hc[0] and c.step >= int(p.push_trigger):
        c.push_at = c.step + int(p.push_delay)
    c.n_hc += int(hc[0])
    c.last_liftoff = np.where(lo, c.step, c.last_liftoff)
    c.last_hc = np.where(hc, c.step, c.last_hc)
    c.phi, c.phi_hat, c.in_contact, c.touching, c.anchor, c.sliding = phi, phi_hat, in_contact, touching, anchor, sliding
    c.step += 1
    code, c.stall_x = outcome.check(_W(idx), p, c.step, d.qpos, d.qvel, c.stall_x)
    if int(code) != Outcome.WALKING:
        c.outcome, c.outcome_step = int(code), c.step


def run(c: CCase, steps: int) -> CCase:
    for _ in range(steps):
        if c.outcome != Outcome.WALKING or c.step >= int(c.p.stop_step):
            break
        step(c)
    return c


def _worker(args):
    cfg, p, s, steps = args
    c = from_state(cfg, p, s)
    t0 = time.perf_counter()
    n0 = c.step
    run(c, steps)
    return {"steps": c.step - n0, "wall_s": time.perf_counter() - t0, "outcome": c.outcome,
            "outcome_step": c.outcome_step}


def throughput(cfg: WalkerConfig, cases: list, steps: int, processes: int | None = None, worker=None) -> dict:
    """Run ``cases`` ((p, s) pairs of numpy single-case params and states) for up to ``steps`` steps each,
    one process per core (``processes``: default all cores); total steps per second of wall time.
    ``worker``: a module-level ``(cfg, p, s, steps) -> {steps, wall_s, outcome, outcome_step}`` (default:
    this module's, the controller in numpy; ``baseline_numba`` passes its compiled one)."""
    n = processes or os.cpu_count() or 1
    ctx = mp.get_context("spawn")  # no inherited JAX/XLA threads in the workers
    t0 = time.perf_counter()
    with ctx.Pool(n) as pool:
        out = pool.map(worker or _worker, [(cfg, p, s, steps) for p, s in cases], chunksize=1)
    wall = time.perf_counter() - t0
    total = sum(o["steps"] for o in out)
    rates = [o["steps"] / o["wall_s"] for o in out]
    # The processes step concurrently, n at a time: the total rate is n times the mean per-process rate
    # (process start-up, the import of mujoco and numpy, is not stepping and is left out).
    return {"processes": n, "cases": len(cases), "steps": total, "wall_s": wall,
            "steps_per_s": min(n, len(cases)) * float(np.mean(rates)), "per_process_steps_per_s": float(np.mean(rates)),
            "outcomes": [o["outcome"] for o in out], "outcome_steps": [o["outcome_step"] for o in out]}
