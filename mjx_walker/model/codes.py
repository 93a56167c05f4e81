"""The codes and sizes a walker's state and everything that reads its results share: the outcome codes,
the tally's sizes and "no such step". Plain Python (no jax): results files, limits and plots read them
in a process that never imports jax (the sweep's writer, ``io.writer``)."""

from __future__ import annotations

import enum

TALLY_CONTACTS = 12
"""Right heel contacts recorded per case after the push onset (5 s of walking needs about 6)."""
TALLY_RECENT = 4
"""Latest right heel contacts kept per case (recovery and phase shift)."""
NO_STEP = -(2 ** 30)
"""'No such event' in step-valued fields that are compared with differences (far before any step)."""


class Outcome(enum.IntEnum):
    """Per-case result code, latched inside the jitted step."""

    WALKING = 0
    """Still going (at the end of a run: survived)."""
    FELL = 1
    """Hip below ``outcome.min_hip_height_m`` or |HAT pitch| above ``outcome.max_hat_pitch_rad``."""
    UNSTABLE = 2
    """Non-finite state or |qvel| above ``outcome.max_abs_qvel``: numerics, neither a fall nor survival."""
    STALLED = 3
    """Upright but not walking: the hip advanced less than ``outcome.stall_min_progress_m`` over a
    ``stall_window_s`` window."""


OUTCOME_NAMES = {Outcome.WALKING: "survived", Outcome.FELL: "fell", Outcome.UNSTABLE: "unstable",
                 Outcome.STALLED: "stalled"}
