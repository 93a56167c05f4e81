"""Pattern formation (paper eq. 5): activation by PD feedback on muscle length.

a_m = kappa (xi_m - xi*_m(phi)) + sigma eta_m, clipped to [0, 1], with xi = L / L-bar,
xi* = L*(phi) / L-bar, eta = dL/dt / v_max. The desired length L*(phi) is eq. (1) applied to the
reference joint angles at the leg's phase (``reference.desired_angles``).
"""

from __future__ import annotations

from mjx_walker.model import muscles
from mjx_walker.model._xp import namespace


def activation(L, L_dot, L_star, l_bar, kappa, sigma, v_max):
    """Eq. (5). L, L_dot, L_star: (..., 9) in m, m/s; returns (..., 9) in [0, 1]."""
    u = kappa * (L - L_star) / l_bar + sigma * L_dot / v_max
    return namespace(u).clip(u, 0.0, 1.0)


def desired_length(theta_star, l_bar, arms, theta_bar):
    """L*_m(phi): eq. (1) at the reference angles theta*(phi), (..., 3) rad -> (..., 9) m."""
    return muscles.length(theta_star, l_bar, arms, theta_bar)
