"""The perturbation (paper Sec. 4.2): a horizontal force at the HAT's centre of mass for a window of steps.

The force F (N, + forward) acts at the HAT COM from ``push_start`` for ``push_steps`` steps, or
(``push_trigger`` >= 0) from ``push_delay`` steps after the first right heel contact at or after
step ``push_trigger`` -- "at 30 % of the cycle after the next heel contact" without knowing when
that contact comes. It enters
the dynamics as a generalized force J^T [F, 0, 0], with J the translational Jacobian of the HAT COM
(only the root dofs move the HAT), instead of MJX's ``xfrc_applied``, which would map a wrench through
every body's Jacobian each step.
"""

from __future__ import annotations

import jax.numpy as jnp

from mjx_walker.model import walker
from mjx_walker.model.state import State, WalkerParams


NOT_YET = 2 ** 30
"""The start of a triggered push that is not armed yet (later than any step)."""


def start(p: WalkerParams, s: State):
    """The push's first step: ``push_start``, or for a triggered push the armed step (NOT_YET before)."""
    armed = jnp.where(s.push_at >= 0, s.push_at, NOT_YET)
    return jnp.where(p.push_trigger >= 0, armed, p.push_start)


def arm(p: WalkerParams, s: State, hc_right):
    """``push_at`` after this step: a triggered push arms at the first right heel contact from
    ``push_trigger`` on, to start ``push_delay`` steps later."""
    fire = (p.push_trigger >= 0) & (s.push_at < 0) & hc_right & (s.step >= p.push_trigger)
    return jnp.where(fire, s.step + p.push_delay, s.push_at).astype(s.push_at.dtype)


def active(p: WalkerParams, s: State):
    """Whether the push acts during this step."""
    t0 = start(p, s)
    return (s.step >= t0) & (s.step < t0 + p.push_steps)


def generalized_force(w: walker.Walker, p: WalkerParams, s: State, d):
    """(nv,) generalized force of the push at this step (zero outside its window; needs com_pos)."""
    if not w.index.has_root:
        return jnp.zeros(w.mj_model.nv, d.qvel.dtype)
    com = d.xipos[w.index.hat_body]
    jac = walker.point_jacobian(w, d, com, jnp.asarray(w.hat_dof_mask))  # (nv, 3)
    fx = jnp.where(active(p, s), p.push_force, 0.0)
    return jac[:, 0] * fx
