"""The CPU baseline a performance-minded user would write: MuJoCo C with the controller compiled.

:mod:`mjx_walker.experiments.baseline` steps the model in MuJoCo C with the controller in numpy, which
measures Python (about 2 K steps/s a core). Here the whole loop is one numba-compiled function: per
step it calls MuJoCo's C API directly (``mj_step1``, ``mj_jac`` at the 8 sole points, ``mj_step2``,
through ctypes function pointers, no Python in between) and computes the ground (Sec. 2.1, with the
friction models of ``contact``), the oscillators (eqs. 4, 6, 7), eq. (5), the muscles (eqs. 1-3), the
push and the outcome rules in compiled loops over MuJoCo's own arrays. Same model, dt, ground and
outcome rules as the jitted step with ``sim.dynamics = "mjx"`` and explicit ground dampers; no delays
or activation dynamics (refused), as the numpy baseline.

This is a second implementation of the equations, on purpose (it is what a user would write): the
tests check it against the numpy baseline and the jitted step, state for state. :func:`throughput`
runs one case per process on all cores. Needs ``numba`` (the ``baseline`` extra).
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
import time

import mujoco
import numpy as np

from mjx_walker.config.walker_config import WalkerConfig
from mjx_walker.experiments import baseline
from mjx_walker.model import body
from mjx_walker.model.muscles import PE_EXPONENT_PER_M, SIGN

# indices into the scalar parameter vector
_SCALARS = ("kx", "cx", "kz", "cz", "mu", "mu_static", "mu_sliding", "contact_on", "contact_off", "min_swing",
            "omega", "k_delta", "k_hat", "phi_cont", "phi_off", "kappa", "sigma", "v_max", "reset_mode",
            "reset_start", "push_force", "push_start", "push_steps", "push_trigger", "push_delay", "min_hip_height",
            "max_hat_pitch", "max_abs_qvel", "stall_window", "stall_min_progress", "stop_step")
_I = {k: i for i, k in enumerate(_SCALARS)}


def _lib() -> ctypes.CDLL:
    path = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    if not path:
        raise RuntimeError("libmujoco.so not found beside the mujoco package")
    return ctypes.CDLL(path[0])


def _c_functions():
    """MuJoCo's C entry points with pointer arguments typed as 64-bit integers (the same in the x86-64 and
    aarch64 ABIs), so that compiled code passes MuJoCo's addresses straight through."""
    lib = _lib()
    u64 = ctypes.c_uint64
    f1, f2, fj = lib.mj_step1, lib.mj_step2, lib.mj_jac
    f1.argtypes = f2.argtypes = [u64, u64]
    f1.restype = f2.restype = None
    fj.argtypes = [u64, u64, u64, u64, u64, ctypes.c_int]
    fj.restype = None
    return f1, f2, fj


_KERNEL = None


def _kernel():
    """The compiled loop (built on first use in each process: numba compiles it in a few seconds; not cached
    on disk, since it calls MuJoCo through function pointers of this process)."""
    global _KERNEL
    if _KERNEL is not None:
        return _KERNEL
    import numba

    step1, step2, jac = _c_functions()
    two_pi = 2.0 * math.pi
    sign = SIGN.astype(np.float64)
    pe = float(PE_EXPONENT_PER_M)

    @numba.njit(cache=False)
    def wrap(a):
        return (a + math.pi) % two_pi - math.pi

    @numba.njit(cache=False)
    def run(m_addr, d_addr, steps, qpos, qvel, xpos, xmat, xipos, qfrc_applied, nv, foot_body, hat_body, leg_qpos,
            leg_dof, root_qpos, sole, sc, f_max, l_bar, k_pe, c_pd, arms, theta_bar, ref_coef, ref_offset, ref_scale,
            ref_shift, ist, phi, phi_hat, in_contact, touching, anchor, sliding, fst, dt):
        """Up to ``steps`` steps; ist: [step, outcome, outcome_step, push_at, last_liftoff r/l, last_hc r/l,
        n_hc r], fst: [stall_x]. Returns the steps taken."""
        jacp = np.zeros(3 * nv)
        jacs = np.zeros((2, 4, 3, nv))
        pts = np.zeros((2, 4, 3))
        point = np.zeros(3)
        qfrc = np.zeros(nv)
        fx = np.zeros((2, 4))
        fz = np.zeros((2, 4))
        td = np.zeros(2, np.bool_)
        lo = np.zeros(2, np.bool_)
        hc = np.zeros(2, np.bool_)
        n_ref = (ref_coef.shape[0] - 1) // 2
        th_star = np.zeros(3)
        tau = np.zeros(3)
        taken = 0
        for _ in range(steps):
            step = ist[0]
            if ist[1] != 0 or step >= sc[30]:
                break
            step1(m_addr, d_addr)
            for v in range(nv):
                qfrc[v] = 0.0
            # ground (Sec. 2.1): sole points, their Jacobians and velocities, spring-dampers with friction
            mu, mu_s0, mu_k0 = sc[4], sc[5], sc[6]
            capped = mu > 0
            mu_s = mu if capped else mu_s0
            mu_k = mu if capped else mu_k0
            for f in range(2):
                b = foot_body[f]
                for k in range(4):
                    for i in range(3):
                        point[i] = (xpos[b, i] + xmat[b, 3 * i] * sole[k, 0] + xmat[b, 3 * i + 1] * sole[k, 1]
                                    + xmat[b, 3 * i + 2] * sole[k, 2])
                        pts[f, k, i] = point[i]
                    jac(m_addr, d_addr, jacp.ctypes.data, 0, point.ctypes.data, b)
                    for i in range(3):
                        for v in range(nv):
                            jacs[f, k, i, v] = jacp[i * nv + v]
                    vx = 0.0
                    vz = 0.0
                    for v in range(nv):
                        vx += jacs[f, k, 0, v] * qvel[v]
                        vz += jacs[f, k, 2, v] * qvel[v]
                    x, z = pts[f, k, 0], pts[f, k, 2]
                    tch = z < 0.0
                    if tch and not touching[f, k]:
                        anchor[f, k] = x
                    fzk = max(0.0, -sc[2] * z - sc[3] * vz) if tch else 0.0
                    fxk = (-sc[0] * (x - anchor[f, k]) - sc[1] * vx) if tch else 0.0
                    d_prev = float(sliding[f, k]) if (tch and touching[f, k] and not capped) else 0.0
                    keeps = d_prev != 0 and vx * d_prev > 0
                    breaks = abs(fxk) > mu_s * fzk
                    slides = mu_s > 0 and tch and (keeps or breaks)
                    direction = d_prev if keeps else -(1.0 if fxk > 0 else (-1.0 if fxk < 0 else 0.0))
                    if slides:
                        fs = -direction * (mu_k * fzk)
                        if sc[0] > 0:
                            anchor[f, k] = x + (fs + sc[1] * vx) / sc[0]
                        fxk = fs
                    sliding[f, k] = int(direction) if (slides and not capped) else 0
                    touching[f, k] = tch
                    fx[f, k] = fxk
                    fz[f, k] = fzk
                    for v in range(nv):
                        qfrc[v] += jacs[f, k, 0, v] * fxk + jacs[f, k, 2, v] * fzk
            for f in range(2):
                tot = fz[f, 0] + fz[f, 1] + fz[f, 2] + fz[f, 3]
                now = tot > sc[8] if in_contact[f] else tot > sc[7]
                td[f] = now and not in_contact[f]
                lo[f] = (not now) and in_contact[f]
                in_contact[f] = now
                hc[f] = td[f] and (ist[4 + f] < 0 or step - ist[4 + f] >= sc[9])
            # rhythm generator (eqs. 4, 6, 7)
            on = step >= sc[19]
            mode = int(sc[18])
            r_c = on and (mode & 1) != 0
            r_o = on and (mode & 2) != 0
            any_r = r_c or r_o
            omega, kd = sc[10], sc[11]
            hat0 = phi_hat[0] + dt * (omega - kd * math.sin(phi_hat[0] - phi_hat[1] - math.pi))
            hat1 = phi_hat[1] + dt * (omega - kd * math.sin(phi_hat[1] - phi_hat[0] - math.pi))
            if td[0] and r_c:
                hat0 = sc[13]
            if td[1] and r_c:
                hat1 = sc[13]
            if lo[0] and r_o:
                hat0 = sc[14]
            if lo[1] and r_o:
                hat1 = sc[14]
            kh = sc[12] if any_r else 0.0
            n0 = phi[0] + dt * ((omega - kd * math.sin(phi[0] - phi[1] - math.pi)) - kh * wrap(phi[0] - phi_hat[0]))
            n1 = phi[1] + dt * ((omega - kd * math.sin(phi[1] - phi[0] - math.pi)) - kh * wrap(phi[1] - phi_hat[1]))
            n0 = n0 % two_pi
            n1 = n1 % two_pi
            ph_start0, ph_start1 = phi[0], phi[1]  # eq. (5) uses the phases at the start of the step
            phi[0], phi[1] = n0, n1
            phi_hat[0] = hat0 % two_pi if any_r else n0
            phi_hat[1] = hat1 % two_pi if any_r else n1
            # pattern formation (eq. 5) and muscles (eqs. 1-3)
            for leg in range(2):
                ph = ph_start0 if leg == 0 else ph_start1
                for j in range(3):
                    pj = ph - ref_shift[j]
                    osc = 0.0
                    for kk in range(1, n_ref + 1):
                        osc += math.cos(kk * pj) * ref_coef[kk, j] + math.sin(kk * pj) * ref_coef[n_ref + kk, j]
                    th_star[j] = ref_coef[0, j] + ref_offset[j] + ref_scale[j] * osc
                tau[:] = 0.0
                for mm in range(9):
                    L = l_bar[mm]
                    Ld = 0.0
                    Ls = l_bar[mm]
                    for j in range(3):
                        L += sign[mm] * (qpos[leg_qpos[3 * leg + j]] - theta_bar[j]) * arms[mm, j]
                        Ld += sign[mm] * qvel[leg_dof[3 * leg + j]] * arms[mm, j]
                        Ls += sign[mm] * (th_star[j] - theta_bar[j]) * arms[mm, j]
                    u = sc[15] * (L - Ls) / l_bar[mm] + sc[16] * Ld / sc[17]
                    a = min(max(u, 0.0), 1.0)
                    xi = L / l_bar[mm]
                    eta = Ld / sc[17]
                    kf = 0.32 + 0.71 * math.exp(-1.112 * (xi - 1.0)) * math.sin(3.722 * (xi - 0.656))
                    F = f_max[mm] * kf * (1.0 + math.tanh(3.0 * eta)) * a + c_pd[mm] * Ld + k_pe[mm] * (
                        math.exp(pe * (L - l_bar[mm])) - 1.0)
                    for j in range(3):
                        tau[j] -= sign[mm] * F * arms[mm, j]
                for j in range(3):
                    qfrc[leg_dof[3 * leg + j]] += tau[j]
            # the push: the horizontal force at the HAT COM, as J^T F
            t0 = ist[3] if sc[23] >= 0 else int(sc[21])
            if t0 >= 0 and t0 <= step < t0 + sc[22]:
                for i in range(3):
                    point[i] = xipos[hat_body, i]
                jac(m_addr, d_addr, jacp.ctypes.data, 0, point.ctypes.data, hat_body)
                for v in range(nv):
                    qfrc[v] += jacp[v] * sc[20]
            for v in range(nv):
                qfrc_applied[v] = qfrc[v]
            step2(m_addr, d_addr)
            if sc[23] >= 0 and ist[3] < 0 and hc[0] and step >= sc[23]:
                ist[3] = step + int(sc[24])
            if hc[0]:
                ist[8] += 1
            for f in range(2):
                if lo[f]:
                    ist[4 + f] = step
                if hc[f]:
                    ist[6 + f] = step
            step += 1
            ist[0] = step
            taken += 1
            # outcome rules
            finite = True
            fast = False
            for v in range(nv):
                if not (math.isfinite(qpos[v]) and math.isfinite(qvel[v])):
                    finite = False
                if abs(qvel[v]) > sc[27]:
                    fast = True
            code = 0
            x, hip_z, pitch = qpos[root_qpos[0]], qpos[root_qpos[1]], qpos[root_qpos[2]]
            win = int(sc[28])
            window_end = win > 0 and step % max(win, 1) == 0
            if window_end and x - fst[0] < sc[29]:
                code = 3
            if window_end:
                fst[0] = x
            if hip_z < sc[25] or abs(pitch) > sc[26]:
                code = 1
            if (not finite) or fast:
                code = 2
            if code != 0:
                ist[1] = code
                ist[2] = step
        return taken

    _KERNEL = run
    return _KERNEL


class Case:
    """One case in MuJoCo C with the compiled controller, at a jitted-step state ``s`` (numpy, one case)."""

    def __init__(self, cfg: WalkerConfig, p, s):
        baseline.refuse_unsupported(p)
        if cfg.sim.contact_damping != "explicit":
            raise ValueError("the MuJoCo C baseline steps the ground dampers explicitly (sim.contact_damping)")
        self.m, self.idx = body.build(cfg)
        self.d = mujoco.MjData(self.m)
        self.d.qpos[:] = np.asarray(s.qpos, np.float64)
        self.d.qvel[:] = np.asarray(s.qvel, np.float64)
        f = lambda x: np.array(x, np.float64)
        self.sc = np.array([float(getattr(p, k)) for k in _SCALARS])
        self.arrays = dict(sole=f(p.sole_points), f_max=f(p.f_max), l_bar=f(p.l_bar), k_pe=f(p.k_pe), c_pd=f(p.c_pd),
                           arms=f(p.arms), theta_bar=f(p.theta_bar), ref_coef=f(p.ref_coef), ref_offset=f(p.ref_offset),
                           ref_scale=f(p.ref_scale), ref_shift=f(p.ref_shift))
        self.ist = np.array([int(s.step), int(s.outcome), int(s.outcome_step), int(s.push_at),
                             *np.asarray(s.last_liftoff, np.int64), *np.asarray(s.last_hc, np.int64),
                             int(np.asarray(s.n_hc)[0])], np.int64)
        self.phi, self.phi_hat = f(s.phi), f(s.phi_hat)
        self.in_contact = np.array(s.in_contact, np.bool_)
        self.touching = np.array(s.touching, np.bool_)
        self.anchor = f(s.anchor)
        self.sliding = np.array(s.sliding, np.int64)
        self.fst = np.array([float(s.stall_x)])

    @property
    def step(self) -> int:
        return int(self.ist[0])

    @property
    def outcome(self) -> int:
        return int(self.ist[1])

    @property
    def outcome_step(self) -> int:
        return int(self.ist[2])

    def run(self, steps: int) -> int:
        """Up to ``steps`` steps (fewer if the case ends); the steps taken."""
        fn = _kernel()
        i, d, a = self.idx, self.d, self.arrays
        return int(fn(np.uint64(self.m._address), np.uint64(d._address), steps, d.qpos, d.qvel, d.xpos,
                      d.xmat, d.xipos, d.qfrc_applied, self.m.nv, np.array(i.foot_body, np.int64), int(i.hat_body),
                      np.array(i.leg_qpos, np.int64), np.array(i.leg_dof, np.int64), np.array(i.root_qpos, np.int64),
                      a["sole"], self.sc, a["f_max"], a["l_bar"], a["k_pe"], a["c_pd"], a["arms"], a["theta_bar"],
                      a["ref_coef"], a["ref_offset"], a["ref_scale"], a["ref_shift"], self.ist, self.phi,
                      self.phi_hat, self.in_contact, self.touching, self.anchor, self.sliding, self.fst,
                      float(self.m.opt.timestep)))


def _worker(args):
    cfg, p, s, steps = args
    c = Case(cfg, p, s)
    c.run(1)  # compile outside the timing
    t0 = time.perf_counter()
    n = c.run(steps)
    return {"steps": n, "wall_s": time.perf_counter() - t0, "outcome": c.outcome, "outcome_step": c.outcome_step}


def throughput(cfg: WalkerConfig, cases: list, steps: int, processes: int | None = None) -> dict:
    """``baseline.throughput`` with the compiled controller: ``cases`` ((p, s) pairs, numpy, one case each)
    for up to ``steps`` steps each, one process per core; total steps per second while stepping."""
    return baseline.throughput(cfg, cases, steps, processes, worker=_worker)
