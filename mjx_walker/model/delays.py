"""Neural transmission delays as ring buffers in the state (beyond the paper; Sec. 5.2 names the gap).

A buffer holds the last H + 1 values of a signal (H = ``Walker.history`` steps, a compiled size);
the value written at step n sits at slot n mod (H + 1). A delay of d <= H steps (per-case data)
reads the slot of step n - d, so one compiled batch can mix delays. A vector of delays (one per entry
of the signal's last axis: the proprioceptive delay of each muscle, ``delays.hip_loop_ms`` etc.) reads each
column at its own slot. Before a signal has d steps of history the buffer holds its initial value
(``walker.init_state`` fills it).
"""

from __future__ import annotations

import jax.numpy as jnp


def write(buf, step, x, frozen=False):
    """Buffer with ``x`` stored as the value of ``step`` (a frozen case rewrites the slot unchanged, so
    freezing never copies the whole buffer)."""
    slot = step % buf.shape[0]
    return buf.at[slot].set(jnp.where(frozen, buf[slot], x.astype(buf.dtype)))


def read(buf, step, delay):
    """The value stored for ``step - delay`` (delay in steps, 0 <= delay < buffer length). ``delay`` a
    vector (k,): column j of the signal's last axis (length k) read ``delay[j]`` steps back."""
    delay = jnp.asarray(delay)
    n = buf.shape[0]
    if delay.ndim == 0:
        return buf[(step - delay) % n]
    # One dynamic slot per column, each a static column first: the same values as one slot read when
    # every delay is equal, and in the fused kernel the same number of selects as one slot of the whole signal.
    return jnp.stack([buf[..., j][(step - delay[j]) % n] for j in range(delay.shape[0])], axis=-1)


def delayed(buf, step, x, delay, frozen=False):
    """(buffer after writing ``x`` at ``step``, the signal ``delay`` steps ago). No buffer: (buf, x)."""
    if buf.shape[0] == 0:  # static: no history compiled, no delay possible
        return buf, x
    buf = write(buf, step, x, frozen)
    return buf, read(buf, step, delay)
