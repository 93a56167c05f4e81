"""Walker configuration: TOML -> validated frozen dataclasses (through :mod:`mjx_walker.schema`).

Every physical parameter of the walker lives in a TOML file under ``configs/``; nothing numeric is
hard-coded in the model modules. The TOML tables mirror the dataclass tree (``[body]``, ``[joints]``,
``[ground]``, ``[muscles.IL]`` ...). Loading checks every key: an unknown key is an error with a
did-you-mean suggestion, a missing key is an error (tables added after the first release --
``[push]``, ``[delays]``, ``[activation]``, ``[feedforward]`` and a few keys -- have documented defaults), a value outside
its range is an error naming the field, the value and the range, and cross-checks refuse configs
that make the model meaningless (a heel point in front of the ankle, a contact threshold above body
weight, a time that is not a whole number of steps). Nothing is clamped or rounded silently.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from pathlib import Path
from typing import Any, Mapping

from mjx_walker.config import schema
from mjx_walker.config.schema import ConfigError, choice, flag, integer, number, numbers, table

__all__ = ["ConfigError", "WalkerConfig", "MUSCLES", "LOOP_OF", "JOINTS", "RESET_MODES", "load_config", "load_dict",
           "config_from_dict", "resolve_config", "steps_of"]

MUSCLES = ("IL", "GM", "VA", "BFS", "TA", "SO", "RF", "BFL", "GC")
"""Muscle order used by every array of shape (9,) (paper Sec. 2.2)."""
LOOP_OF = {"IL": "hip", "GM": "hip", "RF": "hip", "BFL": "hip", "VA": "knee", "BFS": "knee",
           "TA": "ankle", "SO": "ankle", "GC": "ankle"}
"""The reflex loop whose delay a muscle's feedback carries (``delays.hip_loop_ms`` etc.): a one-joint muscle
its joint's; the biarticular hamstring (BFL) and rectus femoris (RF) the hip's, the gastrocnemius (GC) the
ankle's, as Geyer & Herr (2010) give their HAM 5 ms (hip) and GAS 20 ms (ankle)."""
JOINTS = ("hip", "knee", "ankle")
RESET_MODES = ("none", "contact", "off", "both")
"""Reset mode names; the integer code is the index (bit 0: contact, bit 1: foot-off)."""


def steps_of(path: str, seconds: float, dt: float, allow_zero: bool = True) -> int:
    """``seconds`` as a whole number of steps of ``dt``; anything else is an error (never rounded)."""
    n = seconds / dt
    k = round(n)
    if abs(n - k) > 1e-9 * max(1.0, abs(n)):  # float noise only (1e-6 let 0.1 step through at 1e5 steps)
        raise ConfigError(f"{path} = {seconds!r} s: must be a whole number of steps of sim.dt_s = {dt!r} s "
                          f"(nearest: {k * dt!r} or {(k + (1 if n > k else -1)) * dt!r} s)")
    if k == 0 and not allow_zero and seconds != 0:
        raise ConfigError(f"{path} = {seconds!r} s: shorter than one step (sim.dt_s = {dt!r} s)")
    return int(k)


@dataclasses.dataclass(frozen=True)
class BodyConfig:
    """Skeleton (paper Sec. 2.1). Lengths in m, masses as fractions of ``mass_kg``."""

    mass_kg: float = number(10, 200, "kg", "whole-body mass M")
    gravity_m_s2: float = number(0, 20, "m/s^2", "gravity (must pull down)", lo_open=True)
    hat_length_m: float = number(0.1, 1.5, "m", "hip to shoulder")
    thigh_length_m: float = number(0.1, 1.0, "m", "hip to knee")
    shank_length_m: float = number(0.1, 1.0, "m", "knee to ankle")
    ankle_height_m: float = number(0.01, 0.3, "m", "ankle joint above the sole line")
    hat_mass_fraction: float = number(0, 1, "", "", lo_open=True)
    thigh_mass_fraction: float = number(0, 1, "", "", lo_open=True)
    shank_mass_fraction: float = number(0, 1, "", "", lo_open=True)
    foot_mass_fraction: float = number(0, 1, "", "", lo_open=True)
    hat_com_fraction: float = number(0, 1, "", "COM distance from the hip / hat_length")
    thigh_com_fraction: float = number(0, 1, "", "COM distance from the hip / thigh_length")
    shank_com_fraction: float = number(0, 1, "", "COM distance from the knee / shank_length")
    hat_gyration_fraction: float = number(0, 1, "", "radius of gyration about the COM / hat_length", lo_open=True)
    thigh_gyration_fraction: float = number(0, 1, "", "", lo_open=True)
    shank_gyration_fraction: float = number(0, 1, "", "", lo_open=True)
    foot_gyration_m: float = number(0, 0.5, "m", "foot radius of gyration about its COM", lo_open=True)
    foot_com_forward_m: float = number(-0.2, 0.3, "m", "foot COM ahead of the ankle")
    foot_com_below_m: float = number(0, 0.2, "m", "foot COM below the ankle")

    def validate(self, path: str) -> None:
        total = self.hat_mass_fraction + 2 * (self.thigh_mass_fraction + self.shank_mass_fraction
                                              + self.foot_mass_fraction)
        if abs(total - 1.0) > 1e-3:
            raise ConfigError(f"body mass fractions sum to {total:.4f}: hat + 2*(thigh+shank+foot) must be 1 (+-1e-3)")


@dataclasses.dataclass(frozen=True)
class JointsConfig:
    """Pin joints with linear viscosity (Sec. 2.1) and the neutral angles of eq. (1)."""

    viscosity_hip_Nms: float = number(0, 100, "N m s/rad")
    viscosity_knee_Nms: float = number(0, 100, "N m s/rad")
    viscosity_ankle_Nms: float = number(0, 100, "N m s/rad")
    neutral_hip_rad: float = number(-1.5, 1.5, "rad")
    neutral_knee_rad: float = number(-2.5, 0.5, "rad")
    neutral_ankle_rad: float = number(-1.5, 1.5, "rad")


@dataclasses.dataclass(frozen=True)
class GroundConfig:
    """Linear spring-damper ground, 4 points per sole (Sec. 2.1); coefficients are per point."""

    sole_length_m: float = number(0.05, 0.4, "m", "heel to 5th-metatarsal head", lo_open=True)
    heel_x_m: float = number(-0.3, 0.1, "m", "heel point ahead of the ankle (negative: behind)")
    inset_m: float = number(0, 0.2, "m", "inner points' distance from heel and toe")
    kx_N_m: float = number(0, 1e7, "N/m", "horizontal stiffness per point")
    cx_Ns_m: float = number(0, 1e6, "N s/m")
    kz_N_m: float = number(0, 1e7, "N/m", "vertical stiffness per point", lo_open=True)
    cz_Ns_m: float = number(0, 1e6, "N s/m")
    contact_on_N: float = number(0, 1000, "N", "foot vertical force above which the foot is in contact")
    contact_off_N: float = number(0, 1000, "N", "foot vertical force below which the foot has left the ground")
    mu: float = number(0, 10, "", "Coulomb cap |F_x| <= mu F_z per point, the anchor sliding, no sliding state "
                       "(a point sticks again whenever its spring force is inside the cap; 0: none). For static "
                       "and sliding friction use mu_static / mu_sliding instead", default=0.0)
    mu_static: float = number(0, 10, "", "static friction coefficient per point: a sticking point slides once its "
                              "|F_x| exceeds mu_static F_z (0: friction off, the spring never slips)", default=0.0)
    mu_sliding: float = number(0, 10, "", "kinetic friction coefficient per point: a sliding point's |F_x| = "
                               "mu_sliding F_z, opposing its sliding velocity; 0 < mu_sliding <= mu_static when "
                               "mu_static > 0, else 0", default=0.0)
    min_swing_s: float = number(0, 1, "s", "a touchdown is a heel contact (a new stride) only after this long "
                                "in the air", default=0.1)

    def validate(self, path: str) -> None:
        """Friction: the cap ``mu`` or the pair (mu_static, mu_sliding), not both; 0 < mu_sliding <= mu_static, or both 0."""
        if self.mu > 0 and (self.mu_static > 0 or self.mu_sliding > 0):
            raise ConfigError(f"ground.mu = {self.mu}: the Coulomb cap is one friction model and ground.mu_static / "
                              f"ground.mu_sliding (now {self.mu_static} / {self.mu_sliding}) the other; give one, "
                              "not both")
        if self.mu_sliding > self.mu_static:
            raise ConfigError(f"ground.mu_sliding = {self.mu_sliding}: allowed range is [0, ground.mu_static] = "
                              f"[0, {self.mu_static:g}] (kinetic friction cannot exceed static friction; "
                              "mu_static = 0 is friction off)")
        if self.mu_static > 0 and self.mu_sliding == 0:
            raise ConfigError(f"ground.mu_sliding = 0 with ground.mu_static = {self.mu_static}: allowed range is "
                              f"(0, {self.mu_static:g}] (a sliding point keeps some friction; both 0: friction off)")

    @property
    def friction(self) -> tuple[float, float]:
        """(mu_s, mu_k) of static and sliding friction; (0, 0): off (``mu``, the cap, is apart)."""
        return (self.mu_static, self.mu_sliding)


@dataclasses.dataclass(frozen=True)
class MuscleConfig:
    """One Hill-type muscle with constant moment arms (eqs. 1-3). Arms are magnitudes (>= 0)."""

    f_max_N: float = number(0, 1e5, "N", "maximum CE force F-bar", lo_open=True)
    l_bar_m: float = number(0, 5, "m", "muscle length at the neutral posture L-bar", lo_open=True)
    arm_hip_m: float = number(0, 0.5, "m")
    arm_knee_m: float = number(0, 0.5, "m")
    arm_ankle_m: float = number(0, 0.5, "m")
    k_pe_N: float = number(0, 1e5, "N", "PE coefficient k_PE of eq. (2)")
    c_pd_Ns_m: float = number(0, 1e5, "N s/m", "PD coefficient c_PD of eq. (2)")


@dataclasses.dataclass(frozen=True)
class MusclesConfig:
    v_max_m_s: float = number(0, 100, "m/s", "maximum contractile velocity (eta = dL/dt / v_max)", lo_open=True)
    IL: MuscleConfig = table()
    GM: MuscleConfig = table()
    VA: MuscleConfig = table()
    BFS: MuscleConfig = table()
    TA: MuscleConfig = table()
    SO: MuscleConfig = table()
    RF: MuscleConfig = table()
    BFL: MuscleConfig = table()
    GC: MuscleConfig = table()


@dataclasses.dataclass(frozen=True)
class CpgConfig:
    """Rhythm generator: eqs. (4), (6), (7)."""

    omega_rad_s: float = number(0, 100, "rad/s", "basic rhythm", lo_open=True)
    k_delta: float = number(0, 100, "1/s", "interlimb coupling K_Delta")
    k_hat: float = number(0, 1000, "1/s", "catch-up gain K_hat of eq. (7)")
    phi_cont_rad: float = number(0, 2 * math.pi, "rad", "phase set at foot contact", hi_open=True)
    duty_factor: float = number(0, 1, "", "phi_off = duty_factor * 2 pi", lo_open=True, hi_open=True)


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Pattern formation, eq. (5)."""

    kappa: float = number(0, 1e4, "", "length gain")
    sigma: float = number(0, 1e3, "", "velocity gain")


@dataclasses.dataclass(frozen=True)
class ReferenceConfig:
    """Desired joint angles from Winter's Appendix A trial, as a Fourier series of phase.

    theta*_j(phi) = mean_j + offset_j + scale_j * (f_j(phi - 2 pi shift_j) - mean_j)
    """

    n_harmonics: int = integer(1, 30, "", "Fourier harmonics")
    hip_source: str = choice(("thigh", "winter_hip"))
    offset_hip_rad: float = number(-0.5, 0.5, "rad")
    offset_knee_rad: float = number(-0.5, 0.5, "rad")
    offset_ankle_rad: float = number(-0.5, 0.5, "rad")
    scale_hip: float = number(0, 3, "")
    scale_knee: float = number(0, 3, "")
    scale_ankle: float = number(0, 3, "")
    shift_hip_cycle: float = number(-0.5, 0.5, "cycle", "phase lag of the reference")
    shift_knee_cycle: float = number(-0.5, 0.5, "cycle")
    shift_ankle_cycle: float = number(-0.5, 0.5, "cycle")


@dataclasses.dataclass(frozen=True)
class InitConfig:
    """Initial state: both legs on the reference posture at phi0 (right) and phi0 + pi (left)."""

    phase_cycle: float = number(0, 1, "cycle", "initial right-leg phase / 2 pi")
    root_vx_m_s: float = number(-5, 5, "m/s", "initial forward speed of the hip")
    root_vz_m_s: float = number(-5, 5, "m/s")
    hat_pitch_rad: float = number(-1, 1, "rad", "HAT pitch, anticlockwise (backward lean) positive")
    height_offset_m: float = number(-0.05, 0.2, "m", "lowest sole point above ground (negative: penetrating)")
    joint_velocity_scale: float = number(0, 2, "", "initial joint velocities = scale * reference velocities")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    dt_s: float = number(1e-5, 5e-3, "s", "integration step", lo_open=True)
    integrator: str = choice(("euler",), "semi-implicit Euler (joint viscosity implicit)")
    record_interval_s: float = number(1e-4, 1, "s", "trajectory sample interval (a whole number of steps)")
    jacobian: str = choice(("sparse", "dense"), "mass-matrix factorisation: 'sparse' is pure JAX; 'dense' "
                           "calls LAPACK on CPU, which deadlocks jaxlib 0.10 on large batches (README)",
                           default="sparse")
    contact_damping: str = choice(("explicit", "implicit"), "the ground dampers (cx, cz) in the Euler step: "
                                  "'explicit' (forces at the step's start velocity; stable only for dt below about "
                                  "0.8 ms) or 'implicit' (backward Euler in velocity, as MuJoCo treats joint "
                                  "viscosity: M + dt (D + C) is factored, C the dampers' J^T c J)",
                                  default="explicit")
    dynamics: str = choice(("mjx", "planar"), "the rigid-body dynamics: 'mjx' (MJX's kinematics, inertia and bias "
                           "forces, the reference) or 'planar' (the same equations of the planar tree in closed form, "
                           "module planar: fewer GPU kernels per step)", default="mjx")
    backend: str = choice(("xla", "pallas", "auto"), "how a chunk of steps runs: 'xla' (vmap of the step in a loop, "
                          "XLA's kernels; the CPU path and the reference), 'pallas' (the whole step fused into one "
                          "Pallas kernel that loops many steps per launch, engine.kernel; needs dynamics = 'planar'; "
                          "on a CPU it runs in interpret mode, for tests) or 'auto' (pallas on a GPU, xla on a CPU)",
                          default="xla")


@dataclasses.dataclass(frozen=True)
class OutcomeConfig:
    """Per-case outcome rules, evaluated inside the jitted step and latched."""

    min_hip_height_m: float = number(0, 2, "m", "fall: hip joint below this height")
    max_hat_pitch_rad: float = number(0, 3.2, "rad", "fall: |HAT pitch| above this", lo_open=True)
    max_abs_qvel: float = number(0, 1e6, "m/s or rad/s", "unstable: any |qvel| above this", lo_open=True)
    stall_window_s: float = number(0, 100, "s", "stall rule window (0 disables; a whole number of steps)")
    stall_min_progress_m: float = number(0, 100, "m", "stalled: hip moved less than this in a window")


@dataclasses.dataclass(frozen=True)
class WalkConfig:
    """The ``walk`` protocol."""

    settle_s: float = number(0, 600, "s", "settling without reset before a reset mode is switched on")
    steady_cycles: int = integer(1, 1000, "", "cycles at the end of a run used for steady-gait metrics")


@dataclasses.dataclass(frozen=True)
class PushConfig:
    """A horizontal force at the HAT's centre of mass (paper Sec. 4.2): + forward, - backward."""

    force_N: float = number(-1e4, 1e4, "N", "push force (0: no push)", default=0.0)
    onset_s: float = number(0, 3600, "s", "push onset, from the start of the run", default=0.0)
    duration_s: float = number(0, 10, "s", "push duration (paper: 0.1 s)", default=0.1)


@dataclasses.dataclass(frozen=True)
class DelaysConfig:
    """Neural transmission delays (beyond the paper, which has none; Sec. 5.2). All 0: the paper's model."""

    proprioceptive_ms: float = number(0, 1000, "ms", "delay of the muscle length/velocity fed back by eq. (5)",
                                      default=0.0)
    contact_ms: float = number(0, 1000, "ms", "delay of the foot-contact/foot-off events driving eqs. (6)-(7)",
                               default=0.0)
    motor_ms: float = number(0, 1000, "ms", "delay from eq. (5)'s output to the muscle", default=0.0)
    hip_loop_ms: float = number(0, 1000, "ms", "proprioceptive delay added for the hip loop's muscles (IL, GM, RF, "
                                "BFL; LOOP_OF)", default=0.0)
    knee_loop_ms: float = number(0, 1000, "ms", "proprioceptive delay added for the knee loop's muscles (VA, BFS)",
                                 default=0.0)
    ankle_loop_ms: float = number(0, 1000, "ms", "proprioceptive delay added for the ankle loop's muscles (TA, SO, GC)",
                                  default=0.0)
    buffer_ms: float = number(0, 1000, "ms", "history kept for the delays (compiled size; each delay <= this)",
                              default=0.0)


@dataclasses.dataclass(frozen=True)
class ActivationConfig:
    """First-order activation dynamics between eq. (5)'s output (excitation) and eq. (2)'s activation."""

    dynamics: bool = flag("off: activation = eq. (5)'s output at once (the paper)", default=False)
    tau_rise_ms: float = number(0, 1000, "ms", "time constant while activation rises", lo_open=True, default=10.0)
    tau_fall_ms: float = number(0, 1000, "ms", "time constant while activation falls", lo_open=True, default=40.0)


def _pattern(muscle: str) -> Any:
    return numbers(-100, 100, "", f"{muscle}'s feedforward excitation: Fourier coefficients a0, a1..aH (cos), "
                   "b1..bH (sin) of the leg's phase, 2 harmonics + 1 of them", min_len=0, max_len=61, default=())


@dataclasses.dataclass(frozen=True)
class TrunkConfig:
    """Trunk-pitch feedback on the stance leg's hip muscles (beyond the paper, off by default).

    e = kp (pitch_ref - pitch) - kd d(pitch)/dt, pitch the HAT's (rad, + backward); a leg in foot contact
    adds +e to its hip extensors' (GM, BFL) command and -e to its hip flexors' (IL, RF), before eq. (5)'s
    clip, through the hip loop's proprioceptive delay (Geyer & Herr 2010's stance hip: the posture term
    that does not need a stiff length servo). ``feedback`` is a compiled switch; the gains are per-case data.
    The stance gate is the foot-contact state the step starts from; the term, gate included, reaches the
    muscles through the hip loop's delay (``delays.proprioceptive_ms`` + ``hip_loop_ms``), not through
    ``delays.contact_ms`` (the delay of the events that drive the oscillators' resets)."""

    feedback: bool = flag("on: the trunk-pitch term is compiled in (a compiled size, like feedforward.harmonics)",
                          default=False)
    kp: float = number(0, 100, "1/rad", "excitation per rad of HAT pitch error", default=0.0)
    kd: float = number(0, 10, "s/rad", "excitation per rad/s of HAT pitch rate", default=0.0)
    pitch_ref_rad: float = number(-0.5, 0.5, "rad", "HAT pitch the term holds (+ backward)", default=0.0)


@dataclasses.dataclass(frozen=True)
class FeedforwardConfig:
    """A phase-driven feedforward excitation beside eq. (5)'s feedback (beyond the paper, off by default).

    u_m = clip((1 - share) u_ff,m(phi) + share u_fb,m, 0, 1), u_fb,m eq. (5)'s PD term before its clip,
    u_ff,m(phi) a Fourier series of the leg's own phase (the pattern formation layer of the two-level
    CPG, driven by the rhythm generator). share = 1 (or harmonics = 0) is the paper's eq. (5)."""

    harmonics: int = integer(0, 30, "", "Fourier harmonics of the patterns (a compiled size; 0: no feedforward)",
                             default=0)
    share: float = number(0, 1, "", "feedback's share of the command (1: eq. 5 alone)", default=1.0)
    IL: tuple = _pattern("IL")
    GM: tuple = _pattern("GM")
    VA: tuple = _pattern("VA")
    BFS: tuple = _pattern("BFS")
    TA: tuple = _pattern("TA")
    SO: tuple = _pattern("SO")
    RF: tuple = _pattern("RF")
    BFL: tuple = _pattern("BFL")
    GC: tuple = _pattern("GC")


@dataclasses.dataclass(frozen=True)
class WalkerConfig:
    body: BodyConfig = table()
    joints: JointsConfig = table()
    ground: GroundConfig = table()
    muscles: MusclesConfig = table()
    cpg: CpgConfig = table()
    controller: ControllerConfig = table()
    reference: ReferenceConfig = table()
    init: InitConfig = table()
    sim: SimConfig = table()
    outcome: OutcomeConfig = table()
    walk: WalkConfig = table()
    push: PushConfig = table(default=PushConfig())
    delays: DelaysConfig = table(default=DelaysConfig())
    activation: ActivationConfig = table(default=ActivationConfig())
    feedforward: FeedforwardConfig = table(default=FeedforwardConfig())
    trunk: TrunkConfig = table(default=TrunkConfig())

    def muscle(self, name: str) -> MuscleConfig:
        return getattr(self.muscles, name)

    def validate(self, path: str) -> None:
        """Cross-checks between sections: what would make the model or a rule meaningless."""
        b, g, o, s = self.body, self.ground, self.outcome, self.sim
        dt = s.dt_s
        if 2 * g.inset_m >= g.sole_length_m:
            raise ConfigError(f"ground.inset_m = {g.inset_m}: must be below sole_length_m / 2 = {g.sole_length_m / 2}")
        if g.contact_off_N > g.contact_on_N:
            raise ConfigError(f"ground.contact_off_N = {g.contact_off_N}: must be <= contact_on_N = {g.contact_on_N}")
        weight = b.mass_kg * b.gravity_m_s2
        if g.contact_on_N >= weight:
            raise ConfigError(f"ground.contact_on_N = {g.contact_on_N} N: must be below the body weight "
                              f"M g = {weight:.1f} N, or a loaded foot would never count as in contact")
        if g.heel_x_m > 0:
            raise ConfigError(f"ground.heel_x_m = {g.heel_x_m} m: the heel point must not be in front of the ankle "
                              "(allowed: <= 0)")
        if g.heel_x_m + g.sole_length_m < 0:
            raise ConfigError(f"ground.heel_x_m + sole_length_m = {g.heel_x_m + g.sole_length_m:.4f} m: the toe "
                              "point must not be behind the ankle (allowed: >= 0)")
        standing = b.thigh_length_m + b.shank_length_m + b.ankle_height_m
        if o.min_hip_height_m >= standing:
            raise ConfigError(f"outcome.min_hip_height_m = {o.min_hip_height_m} m: must be below the standing hip "
                              f"height thigh + shank + ankle = {standing:.3f} m, or every case falls at once")
        if s.backend in ("pallas", "auto") and s.dynamics != "planar":
            raise ConfigError(f"sim.backend = {s.backend!r} needs sim.dynamics = 'planar' (got {s.dynamics!r}): only the "
                              "closed-form planar dynamics are fused into the kernel")
        if s.record_interval_s < dt:
            raise ConfigError(f"sim.record_interval_s = {s.record_interval_s}: must be >= sim.dt_s = {dt}")
        steps_of("sim.record_interval_s", s.record_interval_s, dt)
        if o.stall_window_s:
            steps_of("outcome.stall_window_s", o.stall_window_s, dt, allow_zero=False)
        steps_of("ground.min_swing_s", g.min_swing_s, dt)
        steps_of("walk.settle_s", self.walk.settle_s, dt)
        steps_of("push.onset_s", self.push.onset_s, dt)
        steps_of("push.duration_s", self.push.duration_s, dt)
        d = self.delays
        for k in ("proprioceptive_ms", "contact_ms", "motor_ms", "hip_loop_ms", "knee_loop_ms", "ankle_loop_ms",
                  "buffer_ms"):
            steps_of(f"delays.{k}", getattr(d, k) / 1000.0, dt)
            if getattr(d, k) > d.buffer_ms:
                raise ConfigError(f"delays.{k} = {getattr(d, k)} ms: must be <= delays.buffer_ms = {d.buffer_ms} ms "
                                  "(the history the compiled model keeps)")
        for loop in ("hip", "knee", "ankle"):
            total = d.proprioceptive_ms + getattr(d, f"{loop}_loop_ms")
            if total > d.buffer_ms:
                raise ConfigError(f"delays.{loop}_loop_ms = {getattr(d, f'{loop}_loop_ms')} ms: with delays.proprioceptive_ms "
                                  f"= {d.proprioceptive_ms} ms the {loop} loop's delay is {total} ms, which must be <= "
                                  f"delays.buffer_ms = {d.buffer_ms} ms (the history the compiled model keeps)")
        tr = self.trunk
        if not tr.feedback and (tr.kp or tr.kd or tr.pitch_ref_rad):
            raise ConfigError(f"trunk.kp, kd, pitch_ref_rad = {tr.kp}, {tr.kd}, {tr.pitch_ref_rad} with trunk.feedback = "
                              "false: the term is not compiled in, so the gains would do nothing; set "
                              "trunk.feedback = true, or the gains to 0 (allowed without it: 0)")
        ff = self.feedforward
        n = 2 * ff.harmonics + 1
        for m in MUSCLES:
            got = len(getattr(ff, m))
            if ff.harmonics and got != n:
                raise ConfigError(f"feedforward.{m}: must list 2 feedforward.harmonics + 1 = {n} coefficients, got {got}")
            if not ff.harmonics and got:
                raise ConfigError(f"feedforward.{m}: lists {got} coefficients but feedforward.harmonics = 0 (no "
                                  "feedforward): set harmonics (allowed: 1 to 30) or remove the list")
        if not ff.harmonics and ff.share != 1.0:
            raise ConfigError(f"feedforward.share = {ff.share}: without a pattern (feedforward.harmonics = 0) it "
                              "must be 1 (eq. 5 alone)")


def config_from_dict(data: Mapping[str, Any]) -> WalkerConfig:
    """Validate a nested mapping (as parsed from TOML) into a :class:`WalkerConfig`."""
    return schema.build(WalkerConfig, data, "")


def set_dotted(data: dict, key: str, value: Any) -> None:
    """Set ``data['a']['b']['c'] = value`` for ``key = 'a.b.c'``; the key must be a walker config key.

    Keys of tables with defaults (``push``, ``delays``, ``activation`` and defaulted leaves) may be set
    even when the file omits them.
    """
    if not isinstance(key, str) or not key:
        raise ConfigError(f"override key {key!r}: must be a dotted walker config key such as controller.kappa")
    parts = key.split(".")
    cls: Any = WalkerConfig
    node = data
    for i, p in enumerate(parts):
        fields = schema.fields_of(cls) if dataclasses.is_dataclass(cls) else {}
        if p not in fields:
            where = ".".join(parts[:i + 1])
            raise ConfigError(f"unknown key '{where}'{schema.did_you_mean(p, fields)}" +
                              (f" in override '{key}'" if where != key else ""))
        f = fields[p]
        last = i == len(parts) - 1
        if f.metadata.get("kind") == "table":
            if last:
                raise ConfigError(f"override '{key}': [{key}] is a table; give a key inside it")
            cls = schema.hints(cls)[p]
            if not isinstance(node, dict):
                raise ConfigError(f"override '{key}': [{'.'.join(parts[:i])}] is not a table in the file")
            node = node.setdefault(p, {})
        else:
            if not last:
                raise ConfigError(f"unknown key '{key}': '{'.'.join(parts[:i + 1])}' is a value, not a table")
            if not isinstance(node, dict):
                raise ConfigError(f"override '{key}': the file's [{'.'.join(parts[:i])}] is not a table")
            node[p] = value


def get_dotted(data: Mapping, key: str) -> Any:
    """``data['a']['b']['c']`` for ``key = 'a.b.c'``; a missing path is a ConfigError naming it."""
    node: Any = data
    for i, part in enumerate(key.split(".")):
        if not isinstance(node, Mapping) or part not in node:
            raise ConfigError(f"unknown key '{'.'.join(key.split('.')[:i + 1])}'")
        node = node[part]
    return node


def field_spec(key: str) -> Mapping[str, Any]:
    """The schema spec of a walker config leaf given as a dotted key (ConfigError if none)."""
    cls: Any = WalkerConfig
    parts = key.split(".")
    for i, p in enumerate(parts):
        fields = schema.fields_of(cls) if dataclasses.is_dataclass(cls) else {}
        if p not in fields:
            raise ConfigError(f"unknown key '{'.'.join(parts[:i + 1])}'{schema.did_you_mean(p, fields)}")
        f = fields[p]
        if f.metadata.get("kind") == "table":
            cls = schema.hints(cls)[p]
        elif i == len(parts) - 1:
            return f.metadata
        else:
            raise ConfigError(f"unknown key '{key}'")
    raise ConfigError(f"'{key}' is a table, not a value")


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``a.b=value`` (value as a TOML value, or a bare string)."""
    if not isinstance(text, str) or "=" not in text:
        raise ConfigError(f"override {text!r}: expected KEY=VALUE, e.g. controller.sigma=6")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"override {text!r}: empty key")
    return key, schema.parse_value(raw.strip())


def load_dict(path: str | Path) -> dict:
    """The parsed TOML of a walker config file (ConfigError on any read or parse failure)."""
    return schema.read_toml(path, "walker config")


def load_config(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> WalkerConfig:
    """Load and validate a walker config; ``None`` loads the packaged default."""
    data = load_dict(default_config_path() if path is None else path)
    for k, v in (overrides or {}).items():
        set_dotted(data, k, v)
    return config_from_dict(data)


def config_to_dict(cfg: Any) -> dict:
    return schema.to_dict(cfg)


def dumps_toml(data: Mapping[str, Any], prefix: str = "") -> str:
    """Write a nested mapping of scalars as TOML (enough for our configs)."""
    scalars, tables = [], []
    for k, v in data.items():
        if isinstance(v, Mapping):
            tables.append((k, v))
        else:
            scalars.append(f"{_toml_key(k)} = {_toml_scalar(v)}")
    out = []
    if prefix and scalars:
        out.append(f"[{prefix}]")
    out.extend(scalars)
    if scalars:
        out.append("")
    for k, v in tables:
        out.append(dumps_toml(v, f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)))
    return "\n".join(out)


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else _toml_scalar(str(k))


def _toml_scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_scalar(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_scalar(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v)} to TOML")


def package_dir(name: str) -> Path:
    """A folder shipped with the package: ``configs`` or ``sweeps`` (wheel: inside ``mjx_walker``;
    source checkout or editable install: at the repository root)."""
    here = Path(__file__).resolve().parents[1]  # the mjx_walker package folder
    for cand in (here / name, here.parent / name):
        if cand.is_dir():
            return cand
    raise ConfigError(f"the packaged '{name}' folder was not found (looked in {here} and {here.parent})")


def default_config_path() -> Path:
    path = package_dir("configs") / "default.toml"
    if not path.is_file():
        raise ConfigError(f"default config not found ({path})")
    return path


def is_file(p: Path) -> bool:
    """``p.is_file()``, False (not an ``OSError``) for a name the OS refuses, e.g. one too long."""
    try:
        return p.is_file()
    except (OSError, ValueError):
        return False


def resolve_config(name: str, base_dir: str | Path | None = None) -> Path:
    """A walker config given by name (``"default"``, ``"ensemble/w01"``: a shipped config) or by path
    (relative to ``base_dir``, e.g. the sweep file's folder, then to the working directory)."""
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"config = {name!r}: must be a config name (e.g. 'default') or a path to a TOML file")
    p = Path(name)
    candidates = []
    if p.suffix == ".toml" or p.is_absolute():
        if base_dir is not None and not p.is_absolute():
            candidates.append(Path(base_dir) / p)
        candidates.append(p)
    else:
        candidates.append(package_dir("configs") / f"{name}.toml")
        if base_dir is not None:
            candidates.append(Path(base_dir) / f"{name}.toml")
    for c in candidates:
        if is_file(c):
            return c.resolve()
    shipped = sorted(str(q.relative_to(package_dir("configs")).with_suffix(""))
                     for q in package_dir("configs").rglob("*.toml"))
    hint = schema.did_you_mean(name, shipped)
    raise ConfigError(f"config = {name!r}: no such file (looked at {', '.join(str(c) for c in candidates)})"
                      f"{hint}; shipped configs: {', '.join(shipped[:12])}{' ...' if len(shipped) > 12 else ''}")
