"""Ground contact (paper Sec. 2.1): a linear spring-damper at each of 4 points per sole.

A point receives force only while it is below the ground (z < 0):

- vertical: F_z = max(0, -k_z z - c_z dz/dt). The clip at 0 keeps the damper from pulling the
  foot into the ground while it rises (the ground cannot pull).
- horizontal: F_x = -k_x (x - x_0) - c_x dx/dt, where the anchor x_0 is the point's x at the step it
  first went below ground (the touchdown point). The anchor stays fixed while the point stays below
  ground. The paper states no friction limit, and by default there is none (``mu = 0``): the point
  never slides past its spring. With ``mu > 0`` (``ground.mu``, beyond the paper) the horizontal
  force is capped at mu F_z and the anchor slides with the point so that the capped force is what the
  spring-damper gives (Coulomb sliding). When the point rises above ground its force drops to zero at
  once and the anchor is forgotten; its next touchdown sets a new anchor.

Foot contact for the controller (eqs. 6-7) is decided from the foot's total vertical force with
hysteresis: a foot in the air lands when the force exceeds ``contact_on_N``; a foot on the ground
leaves when it drops below ``contact_off_N``.

A touchdown counts as a heel contact (a new stride) only after ``ground.min_swing_s`` in the air;
other touchdowns are spurious (chatter, swing scuffing).
"""

from __future__ import annotations

from ._xp import namespace, usum


def point_forces(x, z, vx, vz, anchor, touching_prev, kx, cx, kz, cz, mu=0.0):
    """Ground force on each contact point.

    Args:
      x, z: (...,) point position, m (ground at z = 0).
      vx, vz: (...,) point velocity, m/s.
      anchor: (...,) horizontal anchor x_0, m (meaningful where ``touching_prev``).
      touching_prev: (...,) bool, the point was below ground at the previous step.
      kx, cx, kz, cz: stiffness (N/m) and damping (N s/m) per point.
      mu: Coulomb limit |F_x| <= mu F_z (0: no limit).
    Returns:
      (fx, fz, anchor, touching): forces in N, the updated anchor and below-ground flags.
    """
    xp = namespace(x, z, vx, vz, anchor, kx, mu)
    touching = z < 0.0
    anchor = xp.where(touching & ~touching_prev, x, anchor)
    fz = xp.where(touching, xp.maximum(0.0, -kz * z - cz * vz), 0.0)
    fx = xp.where(touching, -kx * (x - anchor) - cx * vx, 0.0)
    limited = mu > 0
    cap = mu * fz
    slides = limited & (xp.abs(fx) > cap)
    fx_cap = xp.clip(fx, -cap, cap)
    # Sliding: move the anchor so that the spring-damper gives exactly the capped force here.
    safe_kx = xp.where(kx > 0, kx, 1.0)
    anchor = xp.where(slides & (kx > 0), x + (fx_cap + cx * vx) / safe_kx, anchor)
    fx = xp.where(slides, fx_cap, fx)
    return fx, fz, anchor, touching


def foot_contact(fz_foot, in_contact_prev, on_N, off_N):
    """Contact state of each foot from its total vertical force (N), with hysteresis.

    Returns (in_contact, touchdown, liftoff), each bool of the shape of ``fz_foot``.
    """
    in_contact = namespace(fz_foot).where(in_contact_prev, fz_foot > off_N, fz_foot > on_N)
    return in_contact, in_contact & ~in_contact_prev, ~in_contact & in_contact_prev


def heel_contact(touchdown, last_liftoff, step, min_swing):
    """A touchdown after at least ``min_swing`` steps in the air (or with no lift-off yet): a new stride.

    ``last_liftoff`` is the step of the latest lift-off before this one (-1: none); (2,) bool out.
    """
    return touchdown & ((last_liftoff < 0) | (step - last_liftoff >= min_swing))


def damper_weights(fx, fz, touching, cx, cz, mu=0.0):
    """(wx, wz), each (2, 4): the damping (N s/m) of each point direction that an implicit step treats
    implicitly -- c_z where the point is below ground and its vertical force is not clipped at zero, c_x
    where it is below ground and not sliding. A sliding point's force mu F_z depends on the velocity only
    through F_z; that coupling is left explicit (so the capped force uses the start-of-step F_z)."""
    xp = namespace(fx, fz, cx)
    wz = xp.where(touching & (fz > 0.0), cz, 0.0) * xp.ones_like(fz)
    sliding = (mu > 0) & (xp.abs(fx) >= mu * fz)
    wx = xp.where(touching & ~sliding, cx, 0.0) * xp.ones_like(fx)
    return wx, wz


def damping_matrix(jac, wx, wz):
    """(nv, nv) C = sum over points of wx J_x^T J_x + wz J_z^T J_z: minus the derivative of the ground
    forces' damper terms with respect to qvel, for an implicit Euler step.

    Args:
      jac: (2, 4, nv, 3) translational Jacobians of the sole points.
      wx, wz: (2, 4) damping per point direction (N s/m) of :func:`damper_weights`.
    """
    jx, jz = jac[..., 0], jac[..., 2]
    per_point = (jx[..., :, None] * jx[..., None, :] * wx[..., None, None]
                 + jz[..., :, None] * jz[..., None, :] * wz[..., None, None])
    return usum(usum(per_point, 1), 0)  # over points, then feet
