"""State and parameter pytrees of one case, and the per-case result codes.

:class:`WalkerParams` holds every number a case may vary (all leaves are arrays: batch any of them
to sweep it); :class:`State` the dynamic state carried from step to step. The state is lean on
purpose: the MuJoCo quantities derived from ``qpos``/``qvel`` (kinematics, inertia, bias forces) are
recomputed each step from a constant template, so a rollout carries and freezes a few hundred bytes
per case instead of a whole ``mjx.Data``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax

from mjx_walker.config.walker_config import RESET_MODES, ConfigError
from mjx_walker.model.codes import NO_STEP, OUTCOME_NAMES, TALLY_CONTACTS, TALLY_RECENT, Outcome  # noqa: F401


def reset_mode_code(name: str) -> int:
    """'none' -> 0, 'contact' -> 1, 'off' -> 2, 'both' -> 3 (bit 0: contact, bit 1: foot-off)."""
    if name not in RESET_MODES:
        raise ConfigError(f"reset = {name!r}: must be one of {', '.join(RESET_MODES)}")
    return RESET_MODES.index(name)


def pytree_dataclass(cls):
    """Register a dataclass as a JAX pytree with every field a data leaf."""
    fields = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(cls, data_fields=fields, meta_fields=[])


class _Replace:
    def replace(self, **kw):
        return dataclasses.replace(self, **kw)


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class WalkerParams(_Replace):
    """Numeric parameters of one case (all arrays; batch any leaf to sweep it).

    Attributes (units; shapes without batch):
      f_max (N), l_bar (m), k_pe (N), c_pd (N s/m): (9,) muscle parameters (eq. 2).
      arms: (9, 3) moment-arm magnitudes (m) at hip, knee, ankle (eq. 1).
      theta_bar: (3,) neutral joint angles (rad).
      v_max: () maximum contractile velocity (m/s).
      kappa, sigma: () gains of eq. (5).
      omega (rad/s), k_delta (1/s), k_hat (1/s), phi_cont (rad), phi_off (rad): () eqs. (4), (6), (7).
      ref_coef: (2n+1, 3) Fourier coefficients of the reference angles (rad).
      ref_offset (rad), ref_scale, ref_shift (rad): (3,) per-joint reference transform.
      sole_points: (4, 3) contact points in the foot frame (m).
      kx, kz (N/m), cx, cz (N s/m): () ground coefficients per point.
      mu: () the Coulomb cap |F_x| <= mu F_z per point (``contact.point_forces``; 0: none).
      mu_static, mu_sliding: () static and kinetic friction coefficients per point (``contact``; mu_static
        0: friction off, no limit on |F_x|).
      contact_on, contact_off: () foot-contact thresholds on vertical force (N).
      min_swing: () int32 steps in the air before a touchdown counts as a heel contact.
      min_hip_height (m), max_hat_pitch (rad), max_abs_qvel: () outcome rules.
      stall_window: () int32 steps (0: off); stall_min_progress: () m.
      stop_step: () int32 step at which the case ends (survived if still walking).
      orbit_q (3, nq), orbit_v (3, nv), orbit_phi (3, 2): the unperturbed gait's states ``orbit_lag`` - 1,
        ``orbit_lag`` and + 1 steps after a right heel contact (three copies of the state just after it
        for lag 0). Early acceptance: a pushed case back on this orbit ends as survived
        (``outcome.orbit_distance``; x is ignored); orbit_lag: () int32 (0: just after the heel contact);
      orbit_scale: (3,) error scales for positions (m, rad), velocities (m/s, rad/s), phases (rad);
      orbit_strides: () int32 consecutive right heel contacts within scale needed (0: no early acceptance).
      reset_mode: () int32, 0 none, 1 contact, 2 off, 3 both; reset_start: () int32 step it is switched on.
      push_force: () N, horizontal force at the HAT COM (+ forward); push_start, push_steps: () int32.
      push_trigger: () int32; >= 0: the push instead starts ``push_delay`` steps after the first right
        heel contact at or after this step (``push_start`` unused); -1: off.
      delay_prop: (9,) int32 proprioceptive delay of each muscle's length and rate in steps
        (``delays.proprioceptive_ms`` plus its loop's, ``LOOP_OF``); delay_contact, delay_motor: () int32
        delays in steps (every delay <= the compiled history);
      delay_start: () int32 step from which the delays and activation dynamics act (before: none).
      act_dynamics: () 0/1 first-order activation dynamics on; tau_rise, tau_fall: () s.
      ff_coef: (2H+1, 9) Fourier coefficients of the feedforward excitation in the leg's phase (a0, cos,
        sin); H = 0 (``feedforward.harmonics``, a compiled size): (1, 9) zeros, unused, eq. (5) alone.
      ff_share: () feedback's share of the command (``controller.command``).
      trunk: (3,) kp (1/rad), kd (s/rad), pitch_ref (rad) of the trunk-pitch term (``controller.trunk``);
        (0,) without it (``trunk.feedback`` off, a compiled size).
      init_phase (rad), init_vx, init_vz (m/s), init_pitch (rad), init_height (m),
      init_jv_scale: () initial state (see ``walker.init_state``).
    """

    f_max: Any
    l_bar: Any
    k_pe: Any
    c_pd: Any
    arms: Any
    theta_bar: Any
    v_max: Any
    kappa: Any
    sigma: Any
    omega: Any
    k_delta: Any
    k_hat: Any
    phi_cont: Any
    phi_off: Any
    ref_coef: Any
    ref_offset: Any
    ref_scale: Any
    ref_shift: Any
    sole_points: Any
    kx: Any
    cx: Any
    kz: Any
    cz: Any
    mu: Any
    mu_static: Any
    mu_sliding: Any
    contact_on: Any
    contact_off: Any
    min_swing: Any
    min_hip_height: Any
    max_hat_pitch: Any
    max_abs_qvel: Any
    stall_window: Any
    stall_min_progress: Any
    stop_step: Any
    orbit_q: Any
    orbit_v: Any
    orbit_phi: Any
    orbit_scale: Any
    orbit_strides: Any
    orbit_lag: Any
    reset_mode: Any
    reset_start: Any
    push_force: Any
    push_start: Any
    push_steps: Any
    push_trigger: Any
    push_delay: Any
    delay_prop: Any
    delay_contact: Any
    delay_motor: Any
    delay_start: Any
    act_dynamics: Any
    tau_rise: Any
    tau_fall: Any
    ff_coef: Any
    ff_share: Any
    trunk: Any
    init_phase: Any
    init_vx: Any
    init_vz: Any
    init_pitch: Any
    init_height: Any
    init_jv_scale: Any


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class Tally(_Replace):
    """Per-case summaries accumulated inside the step (what a sweep keeps instead of trajectories).

    Attributes:
      min_hat_z: () lowest HAT COM height from the push onset on (m; +inf before).
      hc_after: (TALLY_CONTACTS,) int32 steps of the first right heel contacts from the push onset
        (-1: none yet).
      n_hc_after: () int32 right heel contacts from the push onset.
      hc_recent: (TALLY_RECENT,) int32 steps of the latest right heel contacts, newest last (NO_STEP: none).
    """

    min_hat_z: Any
    hc_after: Any
    n_hc_after: Any
    hc_recent: Any


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class History(_Replace):
    """Ring buffers of the delayed signals (length H + 1 = compiled history + 1; H = 0: no delays).

    Attributes:
      prop: (H+1, 2, 2, 9) muscle length (m) and lengthening rate (m/s) of both legs, per step; with the
        trunk-pitch term (H+1, 3, 2, 9), its excitation the third signal (delayed as the lengths are).
      events: (H+1, 2, 2) bool touchdown and lift-off of each foot, per step.
      motor: (H+1, 2, 9) eq. (5) output of both legs, per step.
    """

    prop: Any
    events: Any
    motor: Any


@pytree_dataclass
@dataclasses.dataclass(frozen=True)
class State(_Replace):
    """Dynamic state of one case.

    Attributes:
      qpos: (nq,) generalized positions (m, rad); qvel: (nv,) velocities (m/s, rad/s).
      step: () int32 step count (t = step * dt).
      phi, phi_hat: (2,) phases of the right and left leg (rad), eqs. (4), (6), (7).
      in_contact: (2,) bool foot contact (hysteresis on vertical force).
      touching: (2, 4) bool each sole point below ground; anchor: (2, 4) horizontal spring anchors (m);
      sliding: (2, 4) int8 each sole point's sliding direction (0: sticking, +1 / -1: sliding toward +x /
        -x; always 0 with friction off), ``contact.sliding_point_forces``.
      outcome: () int32 :class:`Outcome`; outcome_step: () int32 step at which it was set (-1: none).
      stall_x: () hip x at the start of the current stall window (m).
      n_touchdown, n_liftoff: (2,) int32 event counts; last_touchdown, last_liftoff: (2,) int32 steps
        of the latest events (-1: none). n_hc, last_hc: (2,) the same for heel contacts.
      grf: (2, 2) last ground force per foot (x, z) (N); act: (2, 9) last activations (eq. 2's a_m).
      push_at: () int32 step a triggered push starts at (-1: not armed; see ``push_trigger``).
      on_orbit: () int32 consecutive right heel contacts (after the push) on the unperturbed orbit;
      accepted: () bool the case was accepted early as survived (``orbit_strides`` reached).
      tally: :class:`Tally`; history: :class:`History`.
    """

    qpos: Any
    qvel: Any
    step: Any
    phi: Any
    phi_hat: Any
    in_contact: Any
    touching: Any
    anchor: Any
    sliding: Any
    outcome: Any
    outcome_step: Any
    stall_x: Any
    n_touchdown: Any
    n_liftoff: Any
    last_touchdown: Any
    last_liftoff: Any
    n_hc: Any
    last_hc: Any
    grf: Any
    act: Any
    push_at: Any
    on_orbit: Any
    accepted: Any
    tally: Tally
    history: History


def done(p: WalkerParams, s: State):
    """Whether a case has ended: an outcome is latched, it reached its stop step or it was accepted early."""
    return (s.outcome != Outcome.WALKING) | (s.step >= p.stop_step) | s.accepted


def to_arrays(s: State, prefix: str = "") -> dict:
    """A state (one case or a batch) as a flat dict of named numpy arrays (``tally.hc_after``, ...)."""
    import numpy as np

    out = {}
    for f in dataclasses.fields(s):
        v = getattr(s, f.name)
        if dataclasses.is_dataclass(v):
            out.update(to_arrays(v, prefix + f.name + "."))
        else:
            out[prefix + f.name] = np.asarray(v)
    return out


# Fields added after states were first saved, and their value in a file written before: the field they
# take their shape from and the dtype. ``sliding`` 0 (every point sticking) is exactly the state any
# friction-off run carries.
_ADDED_FIELDS = {"sliding": ("touching", "int8")}


_NESTED = {"tally": Tally, "history": History}
"""The State fields that are tables of their own."""


def from_arrays(arrays, like: State | None = None) -> State:
    """The inverse of :func:`to_arrays`. With ``like``, shapes and dtypes must match it (ConfigError
    otherwise); without, they are taken from the arrays (bool fields restored from 0/1). A file written
    before a field of ``_ADDED_FIELDS`` existed gets that field's neutral value (``sliding``: 0)."""
    import numpy as np

    arrays = dict(arrays)
    for key, (shape_of, dtype) in _ADDED_FIELDS.items():
        if key not in arrays and shape_of in arrays:
            arrays[key] = np.zeros(np.shape(arrays[shape_of]), dtype)

    bools = {"in_contact", "touching", "history.events", "accepted"}

    def build(cls, ref, prefix):
        kw = {}
        for f in dataclasses.fields(cls):
            key = prefix + f.name
            if f.name in _NESTED and cls is State:
                kw[f.name] = build(_NESTED[f.name], getattr(ref, f.name) if ref is not None else None, key + ".")
                continue
            if key not in arrays:
                raise ConfigError(f"saved state has no '{key}' (written by another version?)")
            a = np.asarray(arrays[key])
            if ref is not None:
                r = np.asarray(getattr(ref, f.name))
                if a.shape != r.shape:
                    raise ConfigError(f"saved state '{key}' has shape {a.shape}, expected {r.shape} (another model "
                                      "or delay history?)")
                a = a.astype(r.dtype)
            elif key in bools:
                a = a.astype(bool)
            kw[f.name] = a
        return cls(**kw)

    return build(State, like, "")


def structure():
    """The pytree structure of a :class:`State` (any case, any batch: the leaves' shapes do not enter it),
    without tracing anything: what a stored program's flat results are unflattened into."""
    import jax

    make = lambda cls: cls(**{f.name: make(_NESTED[f.name]) if cls is State and f.name in _NESTED else 0
                              for f in dataclasses.fields(cls)})
    return jax.tree_util.tree_structure(make(State))
