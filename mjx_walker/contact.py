"""Ground contact (paper Sec. 2.1): a linear spring-damper at each of 4 points per sole.

A point receives force only while it is below the ground (z < 0):

- vertical: F_z = max(0, -k_z z - c_z dz/dt). The clip at 0 keeps the damper from pulling the
  foot into the ground while it rises (the ground cannot pull).
- horizontal: F_x = -k_x (x - x_0) - c_x dx/dt, where the anchor x_0 is the point's x at the step it
  first went below ground (the touchdown point). The anchor stays fixed while the point stays below
  ground; there is no friction cone (the paper states none), so the point never slides past its
  spring. When the point rises above ground its force drops to zero at once and the anchor is
  forgotten; its next touchdown sets a new anchor.

Foot contact for the controller (eqs. 6-7) is decided from the foot's total vertical force with
hysteresis: a foot in the air lands when the force exceeds ``contact_on_N``; a foot on the ground
leaves when it drops below ``contact_off_N``.
"""

from __future__ import annotations

import jax.numpy as jnp

MIN_SWING_S = 0.1
"""A touchdown counts as a heel contact (a new stride) only after this long in the air (s); other
touchdowns are spurious (chatter, swing scuffing). Used by the analysis and the steady-state snapshot."""


def point_forces(x, z, vx, vz, anchor, touching_prev, kx, cx, kz, cz):
    """Ground force on each contact point.

    Args:
      x, z: (...,) point position, m (ground at z = 0).
      vx, vz: (...,) point velocity, m/s.
      anchor: (...,) horizontal anchor x_0, m (meaningful where ``touching_prev``).
      touching_prev: (...,) bool, the point was below ground at the previous step.
      kx, cx, kz, cz: stiffness (N/m) and damping (N s/m) per point.
    Returns:
      (fx, fz, anchor, touching): forces in N, the updated anchor and below-ground flags.
    """
    touching = z < 0.0
    anchor = jnp.where(touching & ~touching_prev, x, anchor)
    fz = jnp.where(touching, jnp.maximum(0.0, -kz * z - cz * vz), 0.0)
    fx = jnp.where(touching, -kx * (x - anchor) - cx * vx, 0.0)
    return fx, fz, anchor, touching


def foot_contact(fz_foot, in_contact_prev, on_N, off_N):
    """Contact state of each foot from its total vertical force (N), with hysteresis.

    Returns (in_contact, touchdown, liftoff), each bool of the shape of ``fz_foot``.
    """
    in_contact = jnp.where(in_contact_prev, fz_foot > off_N, fz_foot > on_N)
    return in_contact, in_contact & ~in_contact_prev, ~in_contact & in_contact_prev
