"""What a steady-state step costs, and why: time the steady-state rollout's chunk program of a sweep
(its batch: every (variant, mode) pair) with and without its recorder and its snapshot lags, and
print one row per variant (compile s, us per step). On a GPU a batch of 4 is launch-bound, so the
difference between the rows is the per-step cost of recording and of keeping snapshots.

    python benchmarks/steady_variants.py [--sweep fig5] [--set KEY=VALUE ...] [--chunks 3] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import numpy as np

from mjx_walker import engine
from mjx_walker.engine import steady
from mjx_walker.experiments import sweep
from mjx_walker.model import walker


def _hc_sample(w, p, s):
    return dict(step=s.step, n_hc=s.n_hc[0], last_hc=s.last_hc[0], outcome=s.outcome)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default="fig5")
    ap.add_argument("--set", action="append", default=[], help="a --sweep-set for the sweep file")
    ap.add_argument("--chunks", type=int, default=3, help="chunks timed per variant (after one warm-up chunk)")
    ap.add_argument("--every", type=int, nargs="*", default=None, help="record intervals to try (steps)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    sw = sweep.load(sweep.resolve_sweep(a.sweep), overrides=a.set)
    w = walker.make_walker(sw.variants[0])
    spec = sw.spec.steady
    p, s = steady.start(w, sw.variants, sw.spec.modes, spec)
    total = steady._steps(spec, w.dt)[1]
    chunk = engine.chunking(total, int(round(1.0 / w.dt)), 5)[0]  # 1 s chunks, a record every 5 steps
    rec = engine.Recorder(5, _hc_sample)
    lags = steady.lags(sweep.orbit_lag_steps(sw))
    everies = a.every if a.every is not None else sorted({rec.every, chunk // 10, chunk})
    variants = [("plain step", None, ())]
    variants += [(f"recorder every {e}", engine.Recorder(e, rec.fn), ()) for e in everies if chunk % e == 0]
    variants += [("snapshot lag 0", None, (0,)), (f"snapshot lags {lags}", None, lags)]
    variants += [(f"recorder every {e} + lags {lags}", engine.Recorder(e, rec.fn), lags) for e in everies if chunk % e == 0]
    dev = jax.devices()[0]
    pd, sd = jax.device_put(p, dev), jax.device_put(s, dev)
    rows = []
    print(f"{'variant':44s} {'compile_s':>9s} {'us/step':>9s}   (batch {int(np.shape(s.step)[0])}, chunk {chunk} steps, "
          f"dt {w.dt:g} s, {dev.device_kind})")
    for name, r, lg in variants:
        fn = jax.jit(engine.make_chunk(w, chunk, r, lg))
        snap = tuple(sd for _ in lg) or None
        t0 = time.perf_counter()
        comp = fn.lower(pd, sd, snap).compile()
        t_c = time.perf_counter() - t0
        st, sn, _ = comp(pd, sd, snap)
        jax.block_until_ready(st)
        t0 = time.perf_counter()
        for _ in range(a.chunks):
            st, sn, recs = comp(pd, st, sn)
        jax.block_until_ready((st, recs))
        us = (time.perf_counter() - t0) / (a.chunks * chunk) * 1e6
        row = dict(variant=name, every=r.every if r else None, lags=list(lg), compile_s=t_c, us_per_step=us,
                   batch=int(np.shape(s.step)[0]), chunk_steps=chunk, dt_s=w.dt, device=dev.device_kind,
                   dtype=str(np.asarray(s.qpos).dtype), sweep=a.sweep, set=a.set)
        rows.append(row)
        print(f"{name:44s} {t_c:9.2f} {us:9.1f}", flush=True)
        if a.out:
            with open(a.out, "w") as f:
                json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
