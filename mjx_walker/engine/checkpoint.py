"""A rollout's checkpoint: the whole batch (host states, snapshots, the current bucket) saved
atomically, and loaded back on ``resume`` only if it was written for the same inputs (fingerprint)."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from mjx_walker.config.outputs import atomic_write
from mjx_walker.config.schema import ConfigError


class RolloutInterrupted(KeyboardInterrupt):
    """Raised after an interrupted rollout saved its checkpoint (message: how to resume)."""


def interrupt_error(path: Path, k: int, n: int) -> RolloutInterrupted:
    return RolloutInterrupted(f"interrupted after chunk {k} of {n}; progress saved to {path} (run again with --resume)")


def save(path: Path, fingerprint: str, s, snap, cur_idx, n_valid: int, k: int) -> None:
    """Atomically write the batch (host states, snapshots, the current bucket) to ``path``."""
    leaves, _ = jax.tree_util.tree_flatten(s)
    arrays = {f"s{i}": np.asarray(x) for i, x in enumerate(leaves)}
    if snap is not None:
        arrays.update({f"n{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_flatten(snap)[0])})

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, fingerprint=np.asarray(fingerprint), chunk=np.asarray(k), cur_idx=np.asarray(cur_idx),
                     n_valid=np.asarray(n_valid), **arrays)
    atomic_write(path, write)


def load(path: Path, fingerprint: str, template, snap_template) -> dict:
    try:
        z = np.load(path, allow_pickle=False)
        fp = str(z["fingerprint"])
        leaves, treedef = jax.tree_util.tree_flatten(template)
        state = jax.tree_util.tree_unflatten(treedef, [np.array(z[f"s{i}"]) for i in range(len(leaves))])
        snap = None
        if snap_template is not None:
            n_leaves, n_def = jax.tree_util.tree_flatten(snap_template)
            snap = jax.tree_util.tree_unflatten(n_def, [np.array(z[f"n{i}"]) for i in range(len(n_leaves))])
        out = {"state": state, "snapshot": snap, "cur_idx": np.asarray(z["cur_idx"]), "chunk": int(z["chunk"]),
               "n_valid": int(z["n_valid"])}
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigError(f"checkpoint {path} is unreadable ({exc}); delete it to start over") from None
    if fp != fingerprint:
        raise ConfigError(f"checkpoint {path} was written for other inputs (the sweep file, config or code changed); "
                          "delete it or use a new --out")
    for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(template)):
        if np.shape(a) != np.shape(b) or np.asarray(a).dtype != np.asarray(b).dtype:
            raise ConfigError(f"checkpoint {path} does not match this batch (shape or precision); delete it or "
                              "use a new --out")
    return out
