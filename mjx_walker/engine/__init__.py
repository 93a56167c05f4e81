"""The engine layer: the one batched rollout every command uses, and the steady states.

:func:`rollout` (:mod:`.loop`) advances a batch of cases (parameter and state pytrees with a leading
case axis) as a host loop over jitted chunks (:mod:`.chunk`), placed over the local devices
(:mod:`.devices`), compiled on demand or ahead (:mod:`.programs`), checkpointed (:mod:`.checkpoint`);
:mod:`.steady` walks each (walker, mode) to its steady gait; :mod:`.progress` is the progress bar.
Knows nothing of what a case means.
"""

from mjx_walker.engine.checkpoint import RolloutInterrupted
from mjx_walker.engine.chunk import Recorder, chunking, default_chunk, full_sample, lean_sample, make_chunk, snapshot_lags
from mjx_walker.engine.devices import CPU_SAFE_BLOCK, MIN_BUCKET, Devices, abstract, take
from mjx_walker.engine.loop import RolloutResult, batch, init_batch, init_shapes, peak_device_bytes, rollout
from mjx_walker.engine.programs import Programs, compile_ahead

__all__ = ["CPU_SAFE_BLOCK", "MIN_BUCKET", "Devices", "Programs", "Recorder", "RolloutInterrupted", "RolloutResult",
           "abstract", "batch", "chunking", "compile_ahead", "default_chunk", "full_sample", "init_batch", "init_shapes", "lean_sample", "make_chunk",
           "peak_device_bytes", "rollout", "snapshot_lags", "take"]
