"""The analysis layer: pure numpy on trajectories and outcome arrays.

:mod:`.gait` (gait metrics of a walk: cycle, duty factor, speed, joint RMS against Winter, GRF peaks)
and :mod:`.limits` (the Fig. 5 stability limits of a results Dataset). Knows nothing of how the
results were made.
"""

__all__ = ["event_steps", "event_times", "events", "gait_metrics", "gait_metrics_batch", "heel_contacts", "jsonable",
           "leg_angles", "phase_wraps", "resample_cycles"]


def __getattr__(name: str):
    """The gait metrics (this layer's main API), imported on first use: :mod:`.gait` needs jax, and the
    limits (:mod:`.limits`) are read where jax is not imported (the sweep's writer process)."""
    if name in __all__:
        from mjx_walker.analysis import gait

        return getattr(gait, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
