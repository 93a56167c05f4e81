"""Pattern formation (paper eq. 5): activation by PD feedback on muscle length.

a_m = kappa (xi_m - xi*_m(phi)) + sigma eta_m, clipped to [0, 1], with xi = L / L-bar,
xi* = L*(phi) / L-bar, eta = dL/dt / v_max. The desired length L*(phi) is eq. (1) applied to the
reference joint angles at the leg's phase (``reference.desired_angles``).
"""

from __future__ import annotations

from mjx_walker.model import muscles
from mjx_walker.model._xp import namespace, usum


def feedback(L, L_dot, L_star, l_bar, kappa, sigma, v_max):
    """Eq. (5)'s PD term before its clip. L, L_dot, L_star: (..., 9) in m, m/s; returns (..., 9)."""
    return kappa * (L - L_star) / l_bar + sigma * L_dot / v_max


def activation(L, L_dot, L_star, l_bar, kappa, sigma, v_max):
    """Eq. (5). L, L_dot, L_star: (..., 9) in m, m/s; returns (..., 9) in [0, 1]."""
    u = feedback(L, L_dot, L_star, l_bar, kappa, sigma, v_max)
    return namespace(u).clip(u, 0.0, 1.0)


def feedforward(coef, phi):
    """u_ff(phi): the feedforward excitation of each leg at its own phase (beyond the paper).

    coef: (2H+1, 9) Fourier coefficients (a0, a1..aH on cos k phi, b1..bH on sin k phi); phi: (...,)
    rad; returns (..., 9), unclipped (``command`` clips the sum)."""
    n = (coef.shape[-2] - 1) // 2
    xp = namespace(phi, coef)
    k = xp.arange(1, n + 1, dtype=coef.dtype)
    kp = phi[..., None, None] * k[:, None]  # (..., H, 1)
    a, b = coef[..., 1:n + 1, :], coef[..., n + 1:, :]
    return coef[..., 0, :] + usum(xp.cos(kp) * a, -2) + usum(xp.sin(kp) * b, -2)


def command(fb, ff, share, extra=0.0):
    """The muscle command with a feedforward pattern: clip((1 - share) u_ff + share u_fb + extra, 0, 1).

    share = 1 is eq. (5); share = 0 the pattern alone. The feedback part and ``extra`` (the trunk-pitch
    term, ``trunk``, not scaled by the share) see the proprioceptive delay (they are computed from the
    delayed signals), the pattern does not; all see the motor delay."""
    u = (1.0 - share) * ff + share * fb + extra
    return namespace(u).clip(u, 0.0, 1.0)


TRUNK_SIGN = (-1.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0)
"""The trunk-pitch term's sign per muscle (``MUSCLES`` order): + hip extensors (GM, BFL), - hip flexors
(IL, RF), 0 the others."""


def trunk(pitch, pitch_rate, stance, gains):
    """The trunk-pitch term (beyond the paper), (2, 9): for a leg in foot contact (``stance``, (2,) bool)
    e = kp (pitch_ref - pitch) - kd pitch_rate on its hip extensors, -e on its hip flexors (pitch + backward,
    rad; rate rad/s; ``gains`` = (kp, kd, pitch_ref)). A forward lean (pitch < pitch_ref) excites the
    stance hip's extensors, which pull the HAT back over the stance leg."""
    xp = namespace(pitch, gains)
    e = gains[0] * (gains[2] - pitch) - gains[1] * pitch_rate
    sign = xp.asarray(TRUNK_SIGN, dtype=gains.dtype)
    return xp.where(stance[:, None], e * sign, 0.0 * sign)


def desired_length(theta_star, l_bar, arms, theta_bar):
    """L*_m(phi): eq. (1) at the reference angles theta*(phi), (..., 3) rad -> (..., 9) m."""
    return muscles.length(theta_star, l_bar, arms, theta_bar)
