"""Rhythm generator: two phase oscillators with phase resetting (paper eqs. 4, 6, 7).

phi[0] is the right leg's phase (the paper's phi), phi[1] the left leg's (psi); phi_hat are the
alternative phases of eq. (6) that jump at foot contact / foot-off, and eq. (7) makes phi catch up
with them at rate K_hat. With no reset enabled the K_hat term is switched off and phi_hat is kept
equal to phi, so the dynamics are exactly eq. (4) and a mode switched on later starts from
phi_hat = phi. All phases are kept in [0, 2 pi).
"""

from __future__ import annotations

import math

from mjx_walker.model._xp import namespace

TWO_PI = 2.0 * math.pi


def wrap(a):
    """Angle difference wrapped to [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi


def coupling(phi, omega, k_delta):
    """Right-hand side of eq. (4) for both legs: omega - K_Delta sin(phi_i - phi_j - pi)."""
    return omega - k_delta * namespace(phi).sin(phi - phi[..., ::-1] - math.pi)


def step(phi, phi_hat, touchdown, liftoff, reset_contact, reset_off, omega, k_delta, k_hat,
         phi_cont, phi_off, dt):
    """One explicit-Euler step of eqs. (6)-(7) (eq. 4 when no reset is enabled).

    Args:
      phi, phi_hat: (2,) phases, rad.
      touchdown, liftoff: (2,) bool foot events at this step.
      reset_contact, reset_off: bool scalars, whether each reset is enabled now.
      omega (rad/s), k_delta (1/s), k_hat (1/s), phi_cont, phi_off (rad), dt (s).
    Returns:
      (phi, phi_hat) after the step.
    """
    xp = namespace(phi, phi_hat, touchdown, reset_contact, omega)
    any_reset = reset_contact | reset_off
    hat = phi_hat + dt * coupling(phi_hat, omega, k_delta)
    # The Dirac terms of eq. (6): an instantaneous jump of phi_hat to phi_cont / phi_off.
    hat = xp.where(touchdown & reset_contact, phi_cont, hat)
    hat = xp.where(liftoff & reset_off, phi_off, hat)
    k = xp.where(any_reset, k_hat, 0.0)
    new = phi + dt * (coupling(phi, omega, k_delta) - k * wrap(phi - phi_hat))
    new = new % TWO_PI
    hat = xp.where(any_reset, hat % TWO_PI, new)
    return new, hat
