"""Ground contact (paper Sec. 2.1): a linear spring-damper at each of 4 points per sole.

A point receives force only while it is below the ground (z < 0):

- vertical: F_z = max(0, -k_z z - c_z dz/dt). The clip at 0 keeps the damper from pulling the
  foot into the ground while it rises (the ground cannot pull).
- horizontal: F_x = -k_x (x - x_0) - c_x dx/dt, where the anchor x_0 is the point's x at the step it
  first went below ground (the touchdown point). The anchor stays fixed while the point stays below
  ground and sticks. When the point rises above ground its force drops to zero at once and the anchor
  is forgotten; its next touchdown sets a new anchor.

Friction (beyond the paper, which states no friction limit; off by default: ``ground.mu_static =
ground.mu_sliding = 0``, the point never slides past its spring). With ``mu_s = ground.mu_static > 0``
and ``0 < mu_k = ground.mu_sliding <= mu_s`` each point is in one of two states, carried in
``State.sliding`` (0: sticking; +1 / -1: sliding forward / backward):

- sticking: the anchored spring-damper above, as long as its force lies in the static cone
  |F_x| <= mu_s F_z. Once it leaves the cone the point breaks loose and slides, starting in the
  direction the spring is pulled away from (the force keeps the spring's pull direction).
- sliding: F_x = -d mu_k F_z, d the sliding direction, i.e. kinetic friction opposing the point's
  sliding velocity. The point keeps sliding while its velocity keeps the sign d (d v_x > 0); when it
  reverses or reaches zero it sticks again if the spring force -k_x (x - x_0) - c_x v_x lies in the
  static cone, else it breaks loose again as above.
- while sliding the anchor follows the foot: x_0 is moved so that the spring-damper at this step gives
  exactly the applied force, -k_x (x - x_0) - c_x v_x = F_x. A point that sticks again therefore starts
  from the friction force it had (changed only by its last step's motion), not from a stale anchor.

``ground.mu = m`` (since version 0.2; exclusive with the pair) is the single stateless Coulomb cap
|F_x| <= m F_z of :func:`point_forces`: the anchor slides while the spring force exceeds the cap, and the
point sticks again at any step its spring force is back inside it (no sliding state, no static/kinetic
distinction). On a first step of contact it equals mu_s = mu_k = m.

Foot contact for the controller (eqs. 6-7) is decided from the foot's total vertical force with
hysteresis: a foot in the air lands when the force exceeds ``contact_on_N``; a foot on the ground
leaves when it drops below ``contact_off_N``.

A touchdown counts as a heel contact (a new stride) only after ``ground.min_swing_s`` in the air;
other touchdowns are spurious (chatter, swing scuffing).
"""

from __future__ import annotations

from mjx_walker.model._xp import namespace, usum


SLIDING_DTYPE = "int8"
"""dtype of the per-point sliding direction (``State.sliding``): -1, 0 or +1."""


def point_forces(x, z, vx, vz, anchor, touching_prev, kx, cx, kz, cz, mu=0.0):
    """Ground force on each contact point with the single Coulomb cap ``ground.mu`` (stateless).

    The cap |F_x| <= mu F_z of ``ground.mu``: where the anchored spring-damper's force exceeds it, the
    force is the cap and the anchor slides so that the spring-damper gives exactly it; a point whose
    spring force lies inside the cap at the next step sticks again, whatever it did before. Kept as it
    was since version 0.2 (the friction maps and findings were measured with it); static and sliding
    friction with a carried sliding state are :func:`sliding_point_forces`, of which this is the case
    mu_s = mu_k = mu with the sliding state forgotten at every step.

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
    # The cap is static and sliding friction with mu_s = mu_k = mu whose sliding state is forgotten at
    # every step: each step starts from sticking (tested equal, bit for bit, to the cap's own formula).
    xp = namespace(x, z, vx, vz, anchor, kx, mu)
    sticking = xp.zeros(xp.shape(x), SLIDING_DTYPE)
    return sliding_point_forces(x, z, vx, vz, anchor, touching_prev, sticking, kx, cx, kz, cz, mu, mu)[:4]


def ground_forces(x, z, vx, vz, anchor, touching_prev, sliding_prev, kx, cx, kz, cz, mu, mu_static, mu_sliding):
    """The ground stage's point forces for either friction model, chosen per case as data (no branch):
    ``mu > 0``, the stateless Coulomb cap of :func:`point_forces`; else static and sliding friction
    (:func:`sliding_point_forces`; ``mu_static = 0``: none). The config allows at most one of them.

    The cap is static/sliding friction with mu_s = mu_k = mu whose sliding state is forgotten at every
    step (each step starts from sticking: exactly :func:`point_forces`), so one formula serves both.
    Returns (fx, fz, anchor, touching, sliding, x_explicit): as :func:`sliding_point_forces` (``sliding``
    stays 0 under the cap, which carries no state), and ``x_explicit``, the sliding points, whose
    horizontal damper an implicit step leaves explicit.
    """
    xp = namespace(x, z, vx, vz, anchor, kx, mu, mu_static)
    capped = mu > 0
    mu_s = xp.where(capped, mu, mu_static)
    mu_k = xp.where(capped, mu, mu_sliding)
    prev = xp.where(capped, 0, xp.asarray(sliding_prev)).astype(SLIDING_DTYPE)
    fx, fz, anchor, touching, sliding = sliding_point_forces(x, z, vx, vz, anchor, touching_prev, prev,
                                                              kx, cx, kz, cz, mu_s, mu_k)
    x_explicit = sliding != 0
    return fx, fz, anchor, touching, xp.where(capped, 0, sliding).astype(SLIDING_DTYPE), x_explicit


def sliding_point_forces(x, z, vx, vz, anchor, touching_prev, sliding_prev, kx, cx, kz, cz, mu_static=0.0,
                         mu_sliding=0.0):
    """Ground force on each contact point, with static and sliding friction (module docstring; Sec. 2.1).

    Args:
      x, z: (...,) point position, m (ground at z = 0).
      vx, vz: (...,) point velocity, m/s.
      anchor: (...,) horizontal anchor x_0, m (meaningful where ``touching_prev``).
      touching_prev: (...,) bool, the point was below ground at the previous step.
      sliding_prev: (...,) int, the point's sliding direction after the previous step (0: sticking,
        +1 / -1: sliding toward +x / -x).
      kx, cx, kz, cz: stiffness (N/m) and damping (N s/m) per point.
      mu_static: static friction coefficient mu_s (0: friction off, no limit: mu_sliding is then unused).
      mu_sliding: kinetic friction coefficient mu_k, 0 < mu_k <= mu_s where mu_s > 0 (checked by the config).
    Returns:
      (fx, fz, anchor, touching, sliding): forces in N, the updated anchor (m), below-ground flags and
      sliding directions (``SLIDING_DTYPE``).
    """
    xp = namespace(x, z, vx, vz, anchor, kx, mu_static, mu_sliding)
    touching = z < 0.0
    anchor = xp.where(touching & ~touching_prev, x, anchor)
    fz = xp.where(touching, xp.maximum(0.0, -kz * z - cz * vz), 0.0)
    fx = xp.where(touching, -kx * (x - anchor) - cx * vx, 0.0)  # the anchored spring-damper (sticking)
    # A fresh touchdown starts sticking (its anchor is new); a point in the air keeps no friction state.
    d_prev = xp.where(touching & touching_prev, xp.asarray(sliding_prev), 0).astype(fx.dtype)
    # Sliding on: the velocity keeps the sliding direction. A zero or reversed velocity ends it; in
    # discrete time a velocity falling to zero under the finite kinetic deceleration crosses zero within
    # a step, so the sign test is the "~zero" test. (A threshold |v| > v_eps would also end a slide that
    # has just broken loose from rest, whose velocity is still ~0: stick-slip on any slope steeper than
    # atan(mu_s).)
    keeps = (d_prev != 0) & (vx * d_prev > 0)
    breaks = xp.abs(fx) > mu_static * fz  # outside the static cone (a sticking point, or one that stopped)
    slides = (mu_static > 0) & touching & (keeps | breaks)
    direction = xp.where(keeps, d_prev, -xp.sign(fx))  # breaking loose: away from the spring's pull
    f_slide = -direction * (mu_sliding * fz)
    # Sliding: the anchor follows the foot, so the spring-damper gives exactly the applied force here.
    safe_kx = xp.where(kx > 0, kx, 1.0)
    anchor = xp.where(slides & (kx > 0), x + (f_slide + cx * vx) / safe_kx, anchor)
    fx = xp.where(slides, f_slide, fx)
    sliding = xp.where(slides, direction, 0.0).astype(SLIDING_DTYPE)
    return fx, fz, anchor, touching, sliding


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


def damper_weights(fz, touching, x_explicit, cx, cz):
    """(wx, wz), each (2, 4): the damping (N s/m) of each point direction that an implicit step treats
    implicitly -- c_z where the point is below ground and its vertical force is not clipped at zero, c_x
    where it is below ground and sticks (not ``x_explicit``: the anchored spring-damper). A sliding
    point's force -d mu_k F_z (or the cap mu F_z) depends on the velocity only through F_z; that coupling
    is left explicit (so the friction force uses the start-of-step F_z)."""
    xp = namespace(fz, cx)
    wz = xp.where(touching & (fz > 0.0), cz, 0.0) * xp.ones_like(fz)
    wx = xp.where(touching & ~x_explicit, cx, 0.0) * xp.ones_like(fz)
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
