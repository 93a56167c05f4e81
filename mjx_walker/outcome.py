"""Per-case outcome rules, checked after every step and latched (the step freezes an ended case).

- unstable: a non-finite qpos/qvel or any |qvel| above ``max_abs_qvel`` (numerics: neither a fall
  nor survival, whatever else holds);
- fell: the hip joint below ``min_hip_height`` or |HAT pitch| above ``max_hat_pitch``;
- stalled: the hip advanced less than ``stall_min_progress`` over a window of ``stall_window`` steps
  (windows end at multiples of the window length; 0 disables the rule): upright is not walking.
"""

from __future__ import annotations

import numpy as np

from ._xp import namespace

from .state import Outcome, WalkerParams


def check(w, p: WalkerParams, step, qpos, qvel, stall_x):
    """(outcome code, new stall_x) after the state at ``step`` (int32 scalar code)."""
    idx = w.index
    xp = namespace(qpos, qvel, step)
    finite = xp.all(xp.isfinite(qpos)) & xp.all(xp.isfinite(qvel))
    unstable = ~finite | xp.any(xp.abs(qvel) > p.max_abs_qvel)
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
