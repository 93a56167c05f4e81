"""Skeleton (paper Sec. 2.1): a planar 7-link MJCF generated from :class:`BodyConfig`.

Links: HAT, thighs, shanks, feet. The root is planar (slide x, slide z, hinge pitch) at the hip
joint; hips, knees and ankles are pin joints with the paper's viscosities (MuJoCo ``damping``,
integrated implicitly by the Euler integrator). All hinge axes are ``(0, -1, 0)``: seen with the
walking direction +x to the right and z up, a positive angle is an anticlockwise rotation of the
distal link relative to the proximal one, the paper's convention; all angles are zero standing
straight with the sole perpendicular to the shank.

MuJoCo's own contacts are disabled: ground forces are computed in JAX (``contact.py``) and applied as
generalized forces. The MJCF is the single source of the geometry; names live in this module.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjx_walker.config.walker_config import WalkerConfig

ROOT_JOINTS = ("root_x", "root_z", "root_pitch")
LEG_JOINTS = ("hip_r", "knee_r", "ankle_r", "hip_l", "knee_l", "ankle_l")
FOOT_BODIES = ("foot_r", "foot_l")
HAT_BODY = "hat"
FIXED_TRUNK_HIP_HEIGHT_M = 1.5
"""In ``fixed_trunk`` mode the HAT is welded to the world with its hip this high (feet in the air)."""

_INTEGRATORS = {"euler": "Euler"}


@dataclasses.dataclass(frozen=True)
class Segments:
    """Derived segment inertial parameters (kg, m, kg m^2)."""

    m_hat: float
    m_thigh: float
    m_shank: float
    m_foot: float
    c_hat: float
    c_thigh: float
    c_shank: float
    i_hat: float
    i_thigh: float
    i_shank: float
    i_foot: float


def segments(cfg: WalkerConfig) -> Segments:
    b = cfg.body
    M = b.mass_kg
    m_hat, m_thigh = b.hat_mass_fraction * M, b.thigh_mass_fraction * M
    m_shank, m_foot = b.shank_mass_fraction * M, b.foot_mass_fraction * M
    return Segments(
        m_hat=m_hat, m_thigh=m_thigh, m_shank=m_shank, m_foot=m_foot,
        c_hat=b.hat_com_fraction * b.hat_length_m,
        c_thigh=b.thigh_com_fraction * b.thigh_length_m,
        c_shank=b.shank_com_fraction * b.shank_length_m,
        i_hat=m_hat * (b.hat_gyration_fraction * b.hat_length_m) ** 2,
        i_thigh=m_thigh * (b.thigh_gyration_fraction * b.thigh_length_m) ** 2,
        i_shank=m_shank * (b.shank_gyration_fraction * b.shank_length_m) ** 2,
        i_foot=m_foot * b.foot_gyration_m ** 2,
    )


def _leg(side: str, y: float, cfg: WalkerConfig, s: Segments) -> str:
    b, j = cfg.body, cfg.joints
    def inertial(mass: float, pos: str, inertia: float) -> str:
        return f'<inertial pos="{pos}" mass="{mass!r}" diaginertia="{inertia!r} {inertia!r} {inertia!r}"/>'
    return f"""
    <body name="thigh_{side}" pos="0 {y} 0">
      <joint name="hip_{side}" type="hinge" axis="0 -1 0" damping="{j.viscosity_hip_Nms!r}"/>
      {inertial(s.m_thigh, f"0 0 {-s.c_thigh!r}", s.i_thigh)}
      <geom type="capsule" fromto="0 0 0 0 0 {-b.thigh_length_m!r}" size="0.04" rgba="0.7 0.5 0.4 1"/>
      <body name="shank_{side}" pos="0 0 {-b.thigh_length_m!r}">
        <joint name="knee_{side}" type="hinge" axis="0 -1 0" damping="{j.viscosity_knee_Nms!r}"/>
        {inertial(s.m_shank, f"0 0 {-s.c_shank!r}", s.i_shank)}
        <geom type="capsule" fromto="0 0 0 0 0 {-b.shank_length_m!r}" size="0.035" rgba="0.7 0.5 0.4 1"/>
        <body name="foot_{side}" pos="0 0 {-b.shank_length_m!r}">
          <joint name="ankle_{side}" type="hinge" axis="0 -1 0" damping="{j.viscosity_ankle_Nms!r}"/>
          {inertial(s.m_foot, f"{b.foot_com_forward_m!r} 0 {-b.foot_com_below_m!r}", s.i_foot)}
          <geom type="box" pos="{cfg.ground.heel_x_m + cfg.ground.sole_length_m / 2!r} 0 {-b.ankle_height_m / 2!r}"
                size="{cfg.ground.sole_length_m / 2!r} 0.04 {b.ankle_height_m / 2!r}" rgba="0.3 0.3 0.6 1"/>
        </body>
      </body>
    </body>"""


def mjcf(cfg: WalkerConfig, fixed_trunk: bool = False) -> str:
    """MJCF text of the walker. ``fixed_trunk`` welds the HAT to the world (in-air tracking mode)."""
    s = segments(cfg)
    b = cfg.body
    if fixed_trunk:
        root = f'<body name="{HAT_BODY}" pos="0 0 {FIXED_TRUNK_HIP_HEIGHT_M}">'
    else:
        root = f"""<body name="{HAT_BODY}" pos="0 0 0">
      <joint name="root_x" type="slide" axis="1 0 0"/>
      <joint name="root_z" type="slide" axis="0 0 1"/>
      <joint name="root_pitch" type="hinge" axis="0 -1 0"/>"""
    return f"""<mujoco model="aoi2008_walker">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.sim.dt_s!r}" gravity="0 0 {-b.gravity_m_s2!r}" integrator="{_INTEGRATORS[cfg.sim.integrator]}" jacobian="{cfg.sim.jacobian}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <geom name="floor" type="plane" size="100 1 0.1" rgba="0.8 0.8 0.8 1"/>
    {root}
      <inertial pos="0 0 {s.c_hat!r}" mass="{s.m_hat!r}" diaginertia="{s.i_hat!r} {s.i_hat!r} {s.i_hat!r}"/>
      <geom type="capsule" fromto="0 0 0 0 0 {b.hat_length_m!r}" size="0.08" rgba="0.5 0.6 0.7 1"/>
      {_leg("r", -0.09, cfg, s)}
      {_leg("l", 0.09, cfg, s)}
    </body>
  </worldbody>
</mujoco>
"""


@dataclasses.dataclass(frozen=True)
class Index:
    """Static addresses into qpos/qvel/bodies, looked up by name (Python ints: static under jit)."""

    has_root: bool
    root_qpos: tuple[int, ...]
    root_dof: tuple[int, ...]
    leg_qpos: tuple[int, ...]
    """(6,) qpos addresses of hip_r, knee_r, ankle_r, hip_l, knee_l, ankle_l."""
    leg_dof: tuple[int, ...]
    foot_body: tuple[int, int]
    hat_body: int
    shank_body: tuple[int, int]
    thigh_body: tuple[int, int]


def index(mj: mujoco.MjModel) -> Index:
    def jid(n: str) -> int:
        i = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, n)
        return int(i)
    def bid(n: str) -> int:
        return int(mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, n))
    has_root = jid("root_x") >= 0
    roots = [jid(n) for n in ROOT_JOINTS] if has_root else []
    legs = [jid(n) for n in LEG_JOINTS]
    return Index(
        has_root=has_root,
        root_qpos=tuple(int(mj.jnt_qposadr[j]) for j in roots),
        root_dof=tuple(int(mj.jnt_dofadr[j]) for j in roots),
        leg_qpos=tuple(int(mj.jnt_qposadr[j]) for j in legs),
        leg_dof=tuple(int(mj.jnt_dofadr[j]) for j in legs),
        foot_body=(bid("foot_r"), bid("foot_l")),
        hat_body=bid(HAT_BODY),
        shank_body=(bid("shank_r"), bid("shank_l")),
        thigh_body=(bid("thigh_r"), bid("thigh_l")),
    )


MODEL_SECTIONS = ("body", "joints", "sim")
"""Config sections that define the compiled MuJoCo model's dynamics (the ground values in the MJCF
only place a visual box). Cases that share these sections share one compiled model."""
MODEL_KEYS = ("delays.buffer_ms", "feedforward.harmonics", "trunk.feedback")
"""Single keys outside those sections that set a compiled size (the delay history length, the
feedforward patterns' length, whether the trunk-pitch term is compiled in)."""
MODEL_TEXT = f"the sections [{'], ['.join(MODEL_SECTIONS)}] and the keys {', '.join(MODEL_KEYS)}"
"""What defines the compiled model, as the refusals name it."""


def is_model_key(key: str) -> bool:
    """Whether a dotted config key changes the compiled model (so it cannot vary inside one batch)."""
    return key.split(".")[0] in MODEL_SECTIONS or key in MODEL_KEYS


def _model_parts(cfg: WalkerConfig) -> dict:
    """Name -> value of what sets the compiled walker: the sections ``[body]``, ``[joints]``, ``[sim]`` and
    the single keys of :data:`MODEL_KEYS`."""
    parts = {f"[{sec}]": getattr(cfg, sec) for sec in MODEL_SECTIONS}
    for k in MODEL_KEYS:
        sec, field = k.split(".")
        parts[k] = getattr(getattr(cfg, sec), field)
    return parts


def model_key(cfg: WalkerConfig) -> tuple:
    """What two configs must share to run on one compiled walker."""
    return tuple(_model_parts(cfg).values())


def model_differences(cfg: WalkerConfig, key: tuple) -> list[str]:
    """The sections and keys in which ``cfg`` differs from a compiled walker's :func:`model_key` (``[]``: none)."""
    return [name for (name, v), k in zip(_model_parts(cfg).items(), key) if v != k]


def build(cfg: WalkerConfig, fixed_trunk: bool = False) -> tuple[mujoco.MjModel, Index]:
    """Compile the MJCF into a MuJoCo model and its static index."""
    mj = mujoco.MjModel.from_xml_string(mjcf(cfg, fixed_trunk))
    return mj, index(mj)


def sole_points_local(cfg: WalkerConfig) -> np.ndarray:
    """(4, 3) contact points in the foot frame (ankle origin): heel, heel+inset, toe-inset, toe."""
    g = cfg.ground
    xs = np.array([g.heel_x_m, g.heel_x_m + g.inset_m, g.heel_x_m + g.sole_length_m - g.inset_m,
                   g.heel_x_m + g.sole_length_m])
    return np.stack([xs, np.zeros(4), np.full(4, -cfg.body.ankle_height_m)], axis=1)


def standing_com_height(cfg: WalkerConfig) -> float:
    """Height h of the whole-body COM above the ankle standing straight (Sec. 3.2), m."""
    s = segments(cfg)
    b = cfg.body
    leg = b.thigh_length_m + b.shank_length_m
    num = (s.m_hat * (leg + s.c_hat) + 2 * s.m_thigh * (leg - s.c_thigh)
           + 2 * s.m_shank * (b.shank_length_m - s.c_shank) + 2 * s.m_foot * (-b.foot_com_below_m))
    return num / b.mass_kg
