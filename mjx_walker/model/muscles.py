"""Hill-type muscles with constant moment arms (paper Sec. 2.2, eqs. 1-3).

Nine muscles per leg in the order of :data:`mjx_walker.config.MUSCLES`:
IL, GM, VA, BFS, TA, SO, RF, BFL, GC. Arrays of muscle parameters have shape (9,); moment arms
have shape (9, 3) for (hip, knee, ankle) and are non-negative magnitudes, the sign being ``sign_m``
of eq. (1). Joint angles are in the paper's convention (radians, anticlockwise of the distal link
positive, zero standing straight).
"""

from __future__ import annotations

import numpy as np

from mjx_walker.model._xp import namespace, usum

from mjx_walker.config.walker_config import MUSCLES, WalkerConfig
SIGN = np.array([-1.0 if m in ("IL", "VA", "TA", "RF") else 1.0 for m in MUSCLES])
"""sign_m of eq. (1): -1 for IL, VA, TA, RF; +1 for GM, BFS, SO, BFL, GC."""

PE_EXPONENT_PER_M = 15.0
"""The 15 in F_PE = k_PE {exp[15 (L - L-bar)] - 1} (eq. 2); L in metres."""


def length(theta, l_bar, arms, theta_bar):
    """Muscle length L_m, eq. (1).

    Args:
      theta: (..., 3) joint angles (hip, knee, ankle), rad.
      l_bar: (9,) muscle length at the neutral posture L-bar_m, m.
      arms: (9, 3) moment-arm magnitudes M_m^j, m.
      theta_bar: (3,) neutral joint angles, rad.
    Returns:
      (..., 9) muscle lengths, m.
    """
    return l_bar + SIGN * usum((theta - theta_bar)[..., None, :] * arms, -1)


def velocity(theta_dot, arms):
    """dL_m/dt from eq. (1) with constant arms: (..., 3) rad/s -> (..., 9) m/s."""
    return SIGN * usum(theta_dot[..., None, :] * arms, -1)


def force_length(xi):
    """k(xi) of eq. (2); k(1) = 1 (to 3e-4, as printed in the paper)."""
    xp = namespace(xi)
    return 0.32 + 0.71 * xp.exp(-1.112 * (xi - 1.0)) * xp.sin(3.722 * (xi - 0.656))


def force_velocity(eta):
    """h(eta) of eq. (2); h(0) = 1, lengthening (eta > 0) raises the force."""
    return 1.0 + namespace(eta).tanh(3.0 * eta)


def force(a, L, L_dot, f_max, l_bar, k_pe, c_pd, v_max):
    """Muscle tension F_m of eq. (2), N.

    Args:
      a: (..., 9) activation in [0, 1].
      L, L_dot: (..., 9) length (m) and lengthening rate (m/s).
      f_max, l_bar, k_pe (N), c_pd (N s/m): (9,) parameters.
      v_max: maximum contractile velocity, m/s (eta = L_dot / v_max).
    """
    xi = L / l_bar
    eta = L_dot / v_max
    f_ce = f_max * force_length(xi) * force_velocity(eta) * a
    f_pd = c_pd * L_dot
    f_pe = k_pe * (namespace(L, l_bar).exp(PE_EXPONENT_PER_M * (L - l_bar)) - 1.0)
    return f_ce + f_pd + f_pe


def joint_torque(F, arms):
    """Joint torques of eq. (3): tau^j = sum_m -sign_m M_m^j F_m. (..., 9) N -> (..., 3) N m."""
    return -usum((SIGN * F)[..., :, None] * arms, -2)


def ankle_gains(cfg: WalkerConfig) -> dict[str, float]:
    """The paper's ankle gains (Sec. 3.2) in units of M g h.

    Sum of kappa (M_m^ankle)^2 F-bar_m / L-bar_m over the ankle flexors (sign -1: TA) and extensors
    (sign +1: SO, GC), for one leg (single support) and for both (double support); h is the
    ankle-to-COM distance standing straight.
    """
    from mjx_walker.model.body import standing_com_height

    mgh = cfg.body.mass_kg * cfg.body.gravity_m_s2 * standing_com_height(cfg)
    flex = ext = 0.0
    for i, name in enumerate(MUSCLES):
        m = cfg.muscle(name)
        g = cfg.controller.kappa * m.arm_ankle_m ** 2 * m.f_max_N / m.l_bar_m
        if SIGN[i] < 0:
            flex += g
        else:
            ext += g
    return {"flexion_double": 2 * flex / mgh, "extension_double": 2 * ext / mgh,
            "flexion_single": flex / mgh, "extension_single": ext / mgh}
