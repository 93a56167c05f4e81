"""Step throughput of the batched walker rollout (a benchmark, not a test).

Usage: python benchmarks/throughput.py [--batches 1 64 512] [--seconds 1.0] [--precision float32]
Prints one row per batch size: device, dtype, batch, compile time, run time of `seconds` of simulated
walking per case, steps/s, case-steps/s and the real-time factor (simulated s per wall s, all cases).
Compile and run are timed separately (the run is the second call of the same compiled function).
"""

from __future__ import annotations

import argparse
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 64])
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--precision", choices=("float32", "float64"), default="float32")
    ap.add_argument("--config", default=None)
    a = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", a.precision == "float64")
    import jax.numpy as jnp
    import numpy as np

    from mjx_walker import model, rollout
    from mjx_walker.config import load_config

    cfg = load_config(a.config)
    w = model.make_walker(cfg)
    every = 10
    n_rec = int(round(a.seconds / (every * w.dt)))
    steps = n_rec * every
    print(f"device {jax.devices()[0]}  dtype {a.precision}  dt {w.dt} s  {steps} steps per case")
    print(f"{'batch':>7} {'compile_s':>10} {'run_s':>8} {'steps/s':>10} {'case-steps/s':>13} {'sim-s/wall-s':>13}")
    for B in a.batches:
        p = model.params_from_config(cfg)
        pb = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + x.shape), p)
        # Vary the initial speed a little so the cases are not identical.
        pb = pb.replace(init_vx=pb.init_vx + jnp.linspace(-0.05, 0.05, B, dtype=pb.init_vx.dtype))
        s = jax.jit(jax.vmap(lambda q: model.init_state(w, q)))(pb)
        snap = jax.vmap(rollout.Snapshot.of)(s)
        fn = rollout.make_chunk(w, n_rec, every, batched=True, lean=True)
        t0 = time.perf_counter()
        out = fn(pb, s, snap)
        jax.block_until_ready(out)
        t1 = time.perf_counter()
        out = fn(pb, s, snap)
        jax.block_until_ready(out)
        t2 = time.perf_counter()
        run = t2 - t1
        print(f"{B:7d} {t1 - t0 - run:10.2f} {run:8.3f} {steps / run:10.0f} {B * steps / run:13.0f} "
              f"{B * steps * w.dt / run:13.1f}", flush=True)
        del out, s, snap, pb
        np.asarray(0)


if __name__ == "__main__":
    main()
