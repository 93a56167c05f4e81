"""The analysis layer: pure numpy on trajectories and outcome arrays.

:mod:`.gait` (gait metrics of a walk: cycle, duty factor, speed, joint RMS against Winter, GRF peaks)
and :mod:`.limits` (the Fig. 5 stability limits of a results Dataset). Knows nothing of how the
results were made.
"""

from mjx_walker.analysis.gait import (  # noqa: E402 (the gait metrics are this layer's main API)
    event_steps, event_times, events, gait_metrics, heel_contacts, jsonable, leg_angles, phase_wraps,
    resample_cycles,
)

__all__ = ["event_steps", "event_times", "events", "gait_metrics", "heel_contacts", "jsonable", "leg_angles",
           "phase_wraps", "resample_cycles"]
