"""The walker's rigid-body dynamics in closed form for a planar tree (``sim.dynamics = "planar"``).

The skeleton (``body``) moves in the x-z plane only: the root's slides lie in that plane and every
hinge turns about the y axis. For such a tree the equations of motion that MuJoCo builds with spatial
algebra (``mjx.kinematics``, ``com_pos``, ``crb``, ``com_vel``, ``passive``, ``rne``) reduce to
short element-wise formulas in the absolute link angles:

- a link's angle theta_b is its parent's plus its own hinges' signed angles; its origin is the
  parent's origin plus the parent-frame offset rotated by the parent's angle (plus its slides);
- the translational Jacobian of a point p on link b has, for each dof v that moves b, the column
  s_v perp(p - a_v) for a hinge (anchor a_v, sign s_v, perp(x, z) = (-z, x)) or the slide's world
  axis;
- the joint-space inertia M = sum_b m_b J_b^T J_b + I_b j_b j_b^T + diag(armature), with J_b the
  Jacobian of link b's centre of mass and j_b its 0 / +-1 angular row (I_b about y);
- the bias force C(q, qd) qd + g(q) = sum_b m_b J_b^T (a0_b - g), with a0_b = sum_v qd_v dJ_v/dt qd
  the COM acceleration at zero qacc (planar: no gyroscopic term, and the angular acceleration at zero
  qacc is zero).

Everything is a fixed, unrolled sum over at most 9 dofs and 7 links: under ``vmap`` it compiles to a
few fused element-wise kernels where MJX's tree scans launch dozens per step (issue 8). The result
is the same model to rounding (``tests/test_planar.py`` checks M, the bias and passive forces, every
Jacobian and whole steps against MJX). :func:`tree` refuses a model that is not planar in this sense.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_walker.model.state import pytree_dataclass, _Replace


@dataclasses.dataclass(frozen=True)
class Tree:
    """Static description of a planar kinematic tree, read from a MuJoCo model (host side, numpy).

    Planar coordinates are (x, z). Bodies are MuJoCo's (0 = world), every parent before its child.
    """

    parent: tuple[int, ...]
    pos: tuple[tuple[float, float], ...]
    """Body origin in its parent's frame (m)."""
    ipos: tuple[tuple[float, float], ...]
    """Centre of mass in the body's frame (m)."""
    mass: tuple[float, ...]
    inertia: tuple[float, ...]
    """Rotational inertia about the y axis through the COM (kg m^2)."""
    joints: tuple[tuple[tuple[int, str, float, float], ...], ...]
    """Per body, its joints in order: (dof, 'hinge' | 'slide', sign or axis x, axis z). A hinge's sign
    is +1 where a positive angle turns the body anticlockwise in (x, z) (axis -y)."""
    moves: np.ndarray
    """(nbody, nv) 1 where dof v moves body b (v is a joint of b or of an ancestor)."""
    armature: tuple[float, ...]
    damping: tuple[float, ...]
    gravity: tuple[float, float]
    y: tuple[float, ...]
    """Each body's constant y (m): motion in x-z does not change it."""
    sign: np.ndarray
    """(nv,) each hinge's sign (0 for a slide)."""

    def __hash__(self) -> int:
        return id(self)

    def __eq__(self, other) -> bool:
        return self is other

    @property
    def nv(self) -> int:
        return len(self.armature)


def tree(mj: mujoco.MjModel) -> Tree:
    """The planar tree of ``mj``; ValueError where the model is not planar in x-z (see module doc)."""
    def bad(what: str):
        raise ValueError(f"sim.dynamics = 'planar' needs a planar model in x-z: {what}")
    if mj.nq != mj.nv:
        bad("nq != nv")
    ident = np.array([1.0, 0, 0, 0])
    if not (np.allclose(mj.body_quat, ident) and np.allclose(mj.body_iquat, ident)):
        bad("a body frame or inertia frame is rotated")
    if np.any(mj.jnt_pos != 0):
        bad("a joint is not at its body's origin")
    if np.any(mj.dof_frictionloss != 0) or np.any(mj.jnt_stiffness != 0):
        bad("joint friction loss or stiffness is not modelled")
    if np.any(mj.qpos0 != 0):
        bad("a joint has a reference position (ref, qpos0 != 0)")
    off = mujoco.mjtDisableBit
    for flag in ("mjDSBL_GRAVITY", "mjDSBL_SPRING", "mjDSBL_DAMPER", "mjDSBL_EULERDAMP"):
        if mj.opt.disableflags & int(getattr(off, flag)):
            bad(f"option flag {flag} is set (gravity, springs, dampers and the implicit damper are modelled on)")
    if np.any(mj.body_gravcomp != 0):
        bad("a body has gravity compensation")
    if mj.opt.density > 0 or mj.opt.viscosity > 0:
        bad("fluid forces (density, viscosity) are not modelled")
    if mj.ntendon or mj.nu or mj.neq:
        bad("tendons, actuators and equality constraints are not modelled")
    if abs(mj.opt.gravity[1]) > 0:
        bad("gravity has a y component")
    joints: list[list[tuple[int, str, float, float]]] = [[] for _ in range(mj.nbody)]
    for j in range(mj.njnt):
        ax = np.asarray(mj.jnt_axis[j], float)
        dof = int(mj.jnt_dofadr[j])
        if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            if not (abs(abs(ax[1]) - 1.0) < 1e-12 and abs(ax[0]) < 1e-12 and abs(ax[2]) < 1e-12):
                bad(f"hinge {j} does not turn about y")
            joints[int(mj.jnt_bodyid[j])].append((dof, "hinge", float(-np.sign(ax[1])), 0.0))
        elif mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE:
            if abs(ax[1]) > 1e-12:
                bad(f"slide {j} leaves the x-z plane")
            joints[int(mj.jnt_bodyid[j])].append((dof, "slide", float(ax[0]), float(ax[2])))
        else:
            bad(f"joint {j} is neither a hinge nor a slide")
    for b in range(mj.nbody):
        if [d for d, *_ in joints[b]] != sorted(d for d, *_ in joints[b]):
            bad("a body's dofs are out of order")
    moves = np.zeros((mj.nbody, mj.nv))
    for b in range(1, mj.nbody):
        moves[b] = moves[int(mj.body_parentid[b])]
        for d, *_ in joints[b]:
            moves[b, d] = 1.0
    inertia = [float(mj.body_inertia[b, 1]) for b in range(mj.nbody)]  # iquat is the identity: y is principal
    y = [0.0] * mj.nbody
    for b in range(1, mj.nbody):
        y[b] = y[int(mj.body_parentid[b])] + float(mj.body_pos[b, 1])
    if np.any(mj.body_ipos[:, 1] != 0):
        bad("a centre of mass is off its body's x-z plane")
    sign = np.zeros(mj.nv)
    for js in joints:
        for d, kind, a, _ in js:
            if kind == "hinge":
                sign[d] = a
    return Tree(parent=tuple(int(v) for v in mj.body_parentid),
                pos=tuple((float(p[0]), float(p[2])) for p in mj.body_pos),
                ipos=tuple((float(p[0]), float(p[2])) for p in mj.body_ipos),
                mass=tuple(float(v) for v in mj.body_mass), inertia=tuple(inertia),
                joints=tuple(tuple(j) for j in joints), moves=moves,
                armature=tuple(float(v) for v in mj.dof_armature), damping=tuple(float(v) for v in mj.dof_damping),
                gravity=(float(mj.opt.gravity[0]), float(mj.opt.gravity[2])), y=tuple(y), sign=sign)


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class Kin(_Replace):
    """The rigid-body quantities of one state (one case), with MJX's names where they have one.

    ``xpos``/``xmat``/``xipos`` are 3-D (y = 0, rotations about y) so that the walker's geometry helpers
    read them as they read an ``mjx.Data``.
    """

    qpos: jax.Array
    qvel: jax.Array
    xpos: jax.Array
    """(nbody, 3) body origins (m)."""
    xmat: jax.Array
    """(nbody, 3, 3) body orientations."""
    xipos: jax.Array
    """(nbody, 3) centres of mass (m)."""
    anchor: jax.Array
    """(nv, 2) each hinge's anchor in (x, z) (zero for a slide)."""
    axis: jax.Array
    """(nv, 2) each slide's world axis in (x, z) (zero for a hinge)."""
    mass: jax.Array
    """(nv, nv) joint-space inertia M (armature included)."""
    qfrc_bias: jax.Array
    """(nv,) C(q, qd) qd + g(q), as MuJoCo's ``qfrc_bias``."""
    qfrc_passive: jax.Array
    """(nv,) joint viscosity -D qd, as MuJoCo's ``qfrc_passive`` for this model."""


def _rot(c, s, v):
    """Rotate the (x, z) vector ``v`` (a pair) anticlockwise by the angle with cosine c and sine s."""
    return (c * v[0] - s * v[1], s * v[0] + c * v[1])


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1])


def _columns(t: Tree, b: int, p, anchor, axis):
    """Jacobian columns (list of nv (x, z) pairs, None where dof v does not move body b) of point p."""
    sign = t.sign
    cols = []
    for v in range(t.nv):
        if not t.moves[b, v]:
            cols.append(None)
        elif sign[v] != 0:
            rx, rz = p[0] - anchor[v][0], p[1] - anchor[v][1]
            cols.append((-sign[v] * rz, sign[v] * rx))
        else:
            cols.append(axis[v])
    return cols


def position(t: Tree, qpos, qvel) -> Kin:
    """Kinematics, inertia, bias and passive forces of one state (the planar ``fwd_position`` plus
    ``com_vel``/``passive``/``rne``; module doc)."""
    dtype = qpos.dtype
    zero = jnp.zeros((), dtype)
    q = [qpos[v] for v in range(t.nv)]
    qd = [qvel[v] for v in range(t.nv)]
    nb = len(t.parent)
    theta, cos, sin, org = [zero] * nb, [1.0 + zero] * nb, [zero] * nb, [(zero, zero)] * nb
    omega = [zero] * nb
    anchor, axis = [(zero, zero)] * t.nv, [(zero, zero)] * t.nv
    frame_omega = [zero] * t.nv  # angular velocity of the frame a slide's axis is fixed in
    for b in range(1, nb):
        par = t.parent[b]
        th, c, s, w = theta[par], cos[par], sin[par], omega[par]
        o = _add(org[par], _rot(c, s, t.pos[b]))
        for d, kind, a, az in t.joints[b]:
            if kind == "slide":
                ax = _rot(c, s, (a, az))
                axis[d], frame_omega[d] = ax, w
                o = _add(o, (ax[0] * q[d], ax[1] * q[d]))
            else:
                anchor[d] = o
                th, w = th + a * q[d], w + a * qd[d]
                c, s = jnp.cos(th), jnp.sin(th)
        theta[b], cos[b], sin[b], org[b], omega[b] = th, c, s, o, w
    com = [_add(org[b], _rot(cos[b], sin[b], t.ipos[b])) for b in range(nb)]
    sign = t.sign

    def velocity(cols):
        vx, vz = zero, zero
        for v, col in enumerate(cols):
            if col is not None:
                vx, vz = vx + col[0] * qd[v], vz + col[1] * qd[v]
        return vx, vz

    # velocity of each hinge's anchor (a point of the body before the hinge: the dofs before it move it)
    anchor_vel = [(zero, zero)] * t.nv
    for b in range(1, nb):
        for d, kind, *_ in t.joints[b]:
            if kind == "hinge":
                cols = _columns(t, b, anchor[d], anchor, axis)
                anchor_vel[d] = velocity([c if (c is not None and v < d) else None for v, c in enumerate(cols)])
    gx, gz = t.gravity
    nv = t.nv
    mass = [[zero] * nv for _ in range(nv)]
    bias = [zero] * nv
    for b in range(1, nb):
        if t.mass[b] == 0 and t.inertia[b] == 0:
            continue
        cols = _columns(t, b, com[b], anchor, axis)
        vc = velocity(cols)
        ax_, az_ = zero, zero  # COM acceleration at zero qacc: sum_v qd_v dJ_v/dt
        for v, col in enumerate(cols):
            if col is None:
                continue
            if sign[v] != 0:  # d/dt s perp(p - a) = s perp(vp - va)
                rx, rz = vc[0] - anchor_vel[v][0], vc[1] - anchor_vel[v][1]
                dj = (-sign[v] * rz, sign[v] * rx)
            else:  # a slide axis turns with its frame
                dj = (-frame_omega[v] * axis[v][1], frame_omega[v] * axis[v][0])
            ax_, az_ = ax_ + dj[0] * qd[v], az_ + dj[1] * qd[v]
        m, inertia = t.mass[b], t.inertia[b]
        fx, fz = m * (ax_ - gx), m * (az_ - gz)
        for v, cv in enumerate(cols):
            if cv is None:
                continue
            bias[v] = bias[v] + cv[0] * fx + cv[1] * fz
            for u in range(v + 1):
                cu = cols[u]
                if cu is None:
                    continue
                mass[v][u] = mass[v][u] + m * (cv[0] * cu[0] + cv[1] * cu[1]) + inertia * sign[v] * sign[u]
    for v in range(nv):
        mass[v][v] = mass[v][v] + t.armature[v]
        for u in range(v):
            mass[u][v] = mass[v][u]
    pair = lambda xs: jnp.stack([jnp.stack([x[0], x[1]]) for x in xs])
    x3 = lambda xs: jnp.stack([jnp.stack([x[0], zero + t.y[b], x[1]]) for b, x in enumerate(xs)])
    xmat = jnp.stack([jnp.stack([jnp.stack([cos[b], zero, -sin[b]]), jnp.stack([zero, 1.0 + zero, zero]),
                                 jnp.stack([sin[b], zero, cos[b]])]) for b in range(nb)])
    return Kin(qpos=qpos, qvel=qvel, xpos=x3(org), xmat=xmat, xipos=x3(com), anchor=pair(anchor), axis=pair(axis),
               mass=jnp.stack([jnp.stack(r) for r in mass]), qfrc_bias=jnp.stack(bias),
               qfrc_passive=-jnp.asarray(t.damping, dtype) * qvel)


def point_jacobian(t: Tree, k: Kin, pts, mask) -> jax.Array:
    """Translational Jacobians (..., nv, 3) of world points ``pts`` (..., 3) fixed to a body whose
    moving dofs are ``mask`` (..., nv) (the planar form of ``walker.point_jacobian``; y column zero)."""
    sign = jnp.asarray(t.sign, pts.dtype)
    rx = pts[..., None, 0] - k.anchor[:, 0]
    rz = pts[..., None, 2] - k.anchor[:, 1]
    jx = -sign * rz + k.axis[:, 0]  # a hinge's axis entry is zero, a slide's sign is zero
    jz = sign * rx + k.axis[:, 1]
    m = jnp.asarray(mask, pts.dtype)
    return jnp.stack([jx * m, jnp.zeros_like(jx), jz * m], axis=-1)
