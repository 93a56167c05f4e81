"""How much feedback delay eq. (5) can carry at each joint: the linear delay margin of its PD loop.

Around a posture where a joint's muscles are unsaturated, eq. (5) (a = kappa (xi - xi*) + sigma eta)
with eqs. (1)-(3) is a joint-space PD servo on the joint angle (linearised; the force-length and
force-velocity factors at 1):

    stiffness K_j = sum_m kappa F-bar_m (M_m^j)^2 / L-bar_m        (the paper's Sec. 3.2 gain, per joint)
    damping   D_j = sum_m sigma F-bar_m (M_m^j)^2 / v_max

acting on a joint of inertia J_j through the activation dynamics (first order, the rise time tau_a) and a
pure delay tau, beside the undelayed damping b_j (joint viscosity plus the muscles' parallel dampers
c_pd (M_m^j)^2):

    J s^2 + b s + (K + D s) e^{-s tau} / (1 + tau_a s) = 0.

The loop L(s) = (K + D s) / ((1 + tau_a s)(J s^2 + b s)) crosses |L| = 1 at omega_c; its phase margin PM
there gives the largest delay the loop carries, tau_max = PM / omega_c. J_j is the joint's diagonal of the
mass matrix (``mujoco.mj_fullM``) at the reference posture with the trunk held: the swing leg's distal
chain about the joint, the lightest load each loop drives and so the fastest (least delay-tolerant) one.

Two bounds per joint: every muscle crossing it unsaturated (the largest gains), and only its strongest
muscle (one side of an agonist-antagonist pair saturated at 0, as during most of a stride). Then, with the
gains scaled by g (kappa and sigma together), the g at which the loop carries 20 ms.

    python benchmarks/delay_margin.py --config configs/human_nodelay.toml --out docs/results/human_cpu_f64/delay_margin.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np

JOINTS = ("hip", "knee", "ankle")


def delay_margin(K: float, D: float, J: float, b: float, tau_a: float) -> tuple[float, float]:
    """(omega_c in rad/s, tau_max in s) of the loop above; tau_max = inf when |L| never reaches 1."""
    w = np.logspace(-1, 5, 200_001)
    s = 1j * w
    mag = np.abs((K + D * s) / ((1 + tau_a * s) * (J * s ** 2 + b * s)))
    cross = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    if cross.size == 0:
        return float("nan"), float("inf")
    # the phase of L term by term (no wrapping): lead of the PD numerator, lag of the activation dynamics,
    # -pi/2 of the integrator and the lag of the damped inertia
    phase = np.arctan2(w * D, K) - np.arctan(w * tau_a) - np.pi / 2 - np.arctan2(w * J, b)
    taus = []
    for i in cross:
        pm = np.pi + phase[i]  # margin to -pi; <= 0: the linear loop is unstable without any delay
        taus.append((max(pm, 0.0) / w[i], w[i]))
    tau, wc = min(taus)
    return float(wc), float(tau)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/human_nodelay.toml")
    ap.add_argument("--target-ms", type=float, default=20.0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()

    import mujoco

    from mjx_walker.config import walker_config as config_mod
    from mjx_walker.model import walker

    cfg = config_mod.load_config(a.config, {})
    w = walker.make_walker(cfg)
    p = walker.params_from_config(cfg, xp=np)
    m, d = w.mj_model, mujoco.MjData(w.mj_model)
    th, _ = walker.reference_angles(p, np.array([0.7 * np.pi, 1.7 * np.pi]))  # right leg in mid-swing
    d.qpos[:] = w.template.qpos
    d.qpos[list(w.index.leg_qpos)] = np.asarray(th).reshape(6)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    kappa, sigma, v_max = float(p.kappa), float(p.sigma), float(p.v_max)
    f, lb, arms, cpd = (np.asarray(x, float) for x in (p.f_max, p.l_bar, p.arms, p.c_pd))
    tau_a = float(p.tau_rise) if cfg.activation.dynamics else 0.0
    visc = m.dof_damping[list(w.index.leg_dof)[:3]]
    names = config_mod.MUSCLES
    rows = []
    for j, jn in enumerate(JOINTS):
        dof = w.index.leg_dof[j]
        J = float(M[dof, dof])
        r2 = arms[:, j] ** 2
        b = float(visc[j] + np.sum(cpd * r2))
        k_m = kappa * f * r2 / lb
        strongest = int(np.argmax(k_m))
        for which, sel in (("all muscles", r2 > 0), (f"strongest ({names[strongest]})", np.arange(len(names)) == strongest)):
            K = float(np.sum(k_m[sel]))
            D = float(np.sum(sigma * f[sel] * r2[sel] / v_max))
            wc, tau = delay_margin(K, D, J, b, tau_a)
            _, tau0 = delay_margin(K, D, J, b, 0.0)  # without activation dynamics (the paper's model)
            # the gain scale g (kappa, sigma together) at which the loop carries the target delay
            g_ok = None
            for g in np.logspace(0, -3, 301):
                if delay_margin(g * K, g * D, J, b, tau_a)[1] >= a.target_ms / 1000.0:
                    g_ok = float(g)
                    break
            rows.append({"joint": jn, "muscles": which, "inertia_kg_m2": J, "K_Nm_rad": K, "D_Nms_rad": D,
                         "b_undelayed_Nms_rad": b, "tau_activation_s": tau_a, "omega_c_rad_s": wc,
                         "tau_max_ms": 1000.0 * tau,
                         "tau_max_without_activation_dynamics_ms": 1000.0 * tau0, f"gain_scale_for_{a.target_ms:g}_ms": g_ok})
    print(f"{'joint':6s} {'muscles':18s} {'J kg m2':>8s} {'K Nm/rad':>9s} {'D Nms/rad':>9s} {'b':>6s} "
          f"{'w_c rad/s':>9s} {'tau_max ms':>10s} {'(no act.)':>9s} {'g for ' + format(a.target_ms, 'g') + ' ms':>12s}")
    for r in rows:
        g = r[f"gain_scale_for_{a.target_ms:g}_ms"]
        print(f"{r['joint']:6s} {r['muscles']:18s} {r['inertia_kg_m2']:8.3f} {r['K_Nm_rad']:9.0f} {r['D_Nms_rad']:9.1f} "
              f"{r['b_undelayed_Nms_rad']:6.1f} {r['omega_c_rad_s']:9.1f} {r['tau_max_ms']:10.2f} "
              f"{r['tau_max_without_activation_dynamics_ms']:9.2f} "
              f"{'-' if g is None else format(g, '.3f'):>12s}")
    if a.out:
        with open(a.out, "w") as fh:
            json.dump({"config": a.config, "kappa": kappa, "sigma": sigma, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
