"""Where a rollout's batches run: the case axis sharded over the local devices (``jax.sharding``, a
1-D ``cases`` mesh; one device: no sharding), batches padded to a multiple of the device count, and the
batch sizes ("buckets") compaction shrinks a batch through."""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

CPU_SAFE_BLOCK = 256
"""Cases per call on CPU when the program contains LAPACK custom calls (measured safe; 1024 hangs)."""
MIN_BUCKET = {"cpu": 64, "gpu": 1024}
"""Compaction never shrinks a batch below this many cases: below it a step costs the same wall time
(a GPU step is launch-bound under ~1000 cases: 5.6 M steps/s at 1,024 cases vs 6.7 k at 1 on an H200),
so a smaller batch would only cost another compile."""


def leading(x) -> bool:
    return hasattr(x, "shape") and len(x.shape) >= 1


def take(tree, idx):
    return jax.tree_util.tree_map(lambda x: x[idx], tree)


def pad_to(n: int, multiple: int) -> int:
    return int(math.ceil(n / multiple) * multiple)


def bucket_sizes(B: int, n_dev: int, min_bucket: int) -> list[int]:
    sizes = [B]
    while sizes[-1] // 2 >= max(min_bucket, 1):
        sizes.append(pad_to(sizes[-1] // 2, n_dev))
    return sorted(set(sizes), reverse=True)


class Devices:
    """Placement of case-axis arrays over the local devices (no-op for one device)."""

    def __init__(self, devices=None):
        self.devices = list(devices) if devices is not None else jax.local_devices()
        self.n = len(self.devices)
        self.cpu = self.devices[0].platform == "cpu"
        self.mesh = Mesh(np.array(self.devices), ("cases",)) if self.n > 1 else None

    def put(self, tree):
        if self.mesh is None:
            return jax.device_put(tree, self.devices[0])
        sh = NamedSharding(self.mesh, PartitionSpec("cases"))
        rep = NamedSharding(self.mesh, PartitionSpec())
        def one(x):
            if getattr(x, "size", 1) == 0:  # an empty array keeps a replicated layout through jax ops
                x = np.zeros(np.shape(x), np.asarray(x).dtype) if not isinstance(x, np.ndarray) else x
            return jax.device_put(x, sh if leading(x) else rep)
        return jax.tree_util.tree_map(one, tree)

    def fix(self, tree):
        """Re-place the (empty) leaves a compiled chunk returned replicated, so the next call matches."""
        if self.mesh is None or tree is None:
            return tree
        return jax.tree_util.tree_map(lambda x: self.put(x) if getattr(x, "size", 1) == 0 else x, tree)


@dataclasses.dataclass(frozen=True)
class Plan:
    """Where a rollout's batches run and which sizes it compiles: the ``devices``, the padded batch ``Bp``
    and the bucket ``sizes`` (they follow from the whole batch alone, so a resumed run compiles the same
    shapes)."""

    devices: Devices
    Bp: int
    sizes: list


def plan(B: int, devices=None, min_bucket: int | None = None, single: bool = False) -> Plan:
    """The :class:`Plan` of a batch of ``B`` cases over ``devices`` (default: all local devices);
    compaction stops at ``min_bucket`` cases (None or 0: :data:`MIN_BUCKET`); ``single``: one bucket,
    the whole batch (the fused backend's, whose compaction reorders cases in place: ``loop.rollout``)."""
    d = Devices(devices)
    Bp = pad_to(B, d.n)
    if single:
        return Plan(d, Bp, [Bp])
    return Plan(d, Bp, bucket_sizes(Bp, d.n, min_bucket or MIN_BUCKET["cpu" if d.cpu else "gpu"]))


def abstract(tree, n: int, devices: Devices):
    """``jax.ShapeDtypeStruct`` leaves of a case-axis tree resized to ``n`` cases and placed as
    ``devices.put`` places them (the arguments to compile a bucket of ``n`` cases ahead)."""
    if tree is None:
        return None
    if devices.mesh is None:
        from jax.sharding import SingleDeviceSharding
        sh = rep = SingleDeviceSharding(devices.devices[0])
    else:
        sh = NamedSharding(devices.mesh, PartitionSpec("cases"))
        rep = NamedSharding(devices.mesh, PartitionSpec())
    def one(x):
        lead = leading(x)
        shape = (n,) + tuple(np.shape(x))[1:] if lead else tuple(np.shape(x))
        dtype = jax.dtypes.canonicalize_dtype(x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype)
        return jax.ShapeDtypeStruct(shape, dtype, sharding=sh if lead else rep)
    return jax.tree_util.tree_map(one, tree)
