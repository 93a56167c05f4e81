"""Per-case outcome rules, checked after every step and latched (the step freezes an ended case).

- unstable: a non-finite qpos/qvel or any |qvel| above ``max_abs_qvel`` (numerics: neither a fall
  nor survival, whatever else holds);
- fell: the hip joint below ``min_hip_height`` or |HAT pitch| above ``max_hat_pitch``;
- stalled: the hip advanced less than ``stall_min_progress`` over a window of ``stall_window`` steps
  (windows end at multiples of the window length; 0 disables the rule): upright is not walking.
"""

from __future__ import annotations

import numpy as np

from mjx_walker.model._xp import namespace, uall, umax, uany, usum

from mjx_walker.model.state import Outcome, WalkerParams


def check(w, p: WalkerParams, step, qpos, qvel, stall_x):
    """(outcome code, new stall_x) after the state at ``step`` (int32 scalar code)."""
    idx = w.index
    xp = namespace(qpos, qvel, step)
    finite = uall(xp.isfinite(qpos)) & uall(xp.isfinite(qvel))
    unstable = ~finite | uany(xp.abs(qvel) > p.max_abs_qvel)
    outcome = xp.asarray(Outcome.WALKING, np.int32)
    if idx.has_root:
        x, hip_z, pitch = qpos[idx.root_qpos[0]], qpos[idx.root_qpos[1]], qpos[idx.root_qpos[2]]
        fell = (hip_z < p.min_hip_height) | (xp.abs(pitch) > p.max_hat_pitch)
        window_end = (p.stall_window > 0) & (step % xp.maximum(p.stall_window, 1) == 0)
        stalled = window_end & (x - stall_x < p.stall_min_progress)
        stall_x = xp.where(window_end, x, stall_x)
        outcome = xp.where(stalled, Outcome.STALLED, outcome)
        outcome = xp.where(fell, Outcome.FELL, outcome)
    outcome = xp.where(unstable, Outcome.UNSTABLE, outcome)
    return outcome.astype(np.int32), stall_x


def orbit_distance(qpos, qvel, phi, ref_q, ref_v, ref_phi, scale):
    """Distance of a state from the unperturbed orbit for early acceptance (dimensionless, <= 1: on it).

    ``ref_*`` hold K consecutive states of the unperturbed gait, one step apart (K, nq), (K, nv), (K, 2);
    the distance is that to the nearest point of the polyline through them, in the max norm of the
    errors divided by ``scale`` (positions, velocities, phases). With K copies of one state it is the
    plain largest scaled error. Through three states one step apart it does not depend on which step a
    heel contact happened to be detected at (a time shift of up to a step moves the state along the
    orbit, not off it). qpos[0] (x) is ignored; phases are compared wrapped.
    """
    import jax.numpy as jnp

    from mjx_walker.model.oscillators import wrap

    def rel(q, v, ph):  # scaled coordinates relative to the first reference state (phases wrapped)
        return jnp.concatenate([(q[1:] - ref_q[0, 1:]) / scale[0], (v - ref_v[0]) / scale[1],
                                wrap(ph - ref_phi[0]) / scale[2]])

    x = rel(qpos, qvel, phi)
    r = [jnp.zeros_like(x)] + [rel(ref_q[k], ref_v[k], ref_phi[k]) for k in range(1, ref_q.shape[0])]
    best = umax(jnp.abs(x))  # to the first reference state itself
    for k in range(ref_q.shape[0] - 1):
        a, b = r[k], r[k + 1]
        ab = b - a
        t = jnp.clip(usum((x - a) * ab) / jnp.maximum(usum(ab * ab), 1e-30), 0.0, 1.0)
        best = jnp.minimum(best, umax(jnp.abs(x - a - t * ab)))
    return best
