"""The fused Pallas chunk (``sim.backend = "pallas"``) against the XLA chunk: agreement, latency, throughput.

For the walker of ``--config`` with the fast settings (planar dynamics, 1 ms step, implicit ground
dampers; ``--set`` for more):

1. agreement: ``--check-cases`` cases (pushes of -100..+100 N at 0.3 s, the four reset modes in turn)
   walk ``--check-steps`` steps with both backends; max |difference| of qpos / qvel and how many
   outcome codes differ;
2. timing: for each batch of ``--batches``, unpushed cases, one chunk of ``--steps`` steps per launch
   (every case stepped to the end: no early exit; ``walking_at_end`` says how many still walked),
   compile and run timed apart, both backends; us a step and steps/s;

prints a table and writes it as JSON (``--out``) after every row. On a CPU the kernel runs in interpret
mode (agreement only makes sense there; timings are of the interpreter).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import traceback

import jax
import jax.numpy as jnp
import numpy as np


FAST = {"sim.dynamics": "planar", "sim.dt_s": 0.001, "sim.contact_damping": "implicit"}
"""The fast settings both kernel benchmarks time (fig5's: planar dynamics, 1 ms, implicit ground dampers)."""


def setup(config, sets):
    """(cfg, walker, doc): the walker of ``config`` with :data:`FAST` and the ``--set`` overrides, and the
    results document's header (device, jax, host, dtype, overrides)."""
    from mjx_walker.config import walker_config as config_mod
    from mjx_walker.model import walker

    over = dict(FAST)
    over.update(dict(config_mod.parse_override(t) for t in sets))
    cfg = config_mod.load_config(config, over)
    dev = jax.devices()[0]
    doc = {"device": getattr(dev, "device_kind", str(dev)), "platform": dev.platform, "jax": jax.__version__,
           "host": platform.node(), "dtype": str(np.dtype(walker.native_dtype())), "overrides": over}
    return cfg, walker.make_walker(cfg), doc


def agreement(ref, got) -> dict:
    """How the fused chunk's end states ``got`` differ from the XLA chunk's ``ref``."""
    return {"max_abs_qpos": float(jnp.max(jnp.abs(ref.qpos - got.qpos))),
            "max_abs_qvel": float(jnp.max(jnp.abs(ref.qvel - got.qvel))),
            "outcome_differs": int(jnp.sum(ref.outcome != got.outcome)),
            "fell_xla": int(jnp.sum(ref.outcome == 1)), "fell_pallas": int(jnp.sum(got.outcome == 1)),
            "n_hc_differs": int(jnp.sum(ref.n_hc != got.n_hc))}


def batch_of(w, cfg, n: int, steps: int, walker, engine, push: bool = True):
    """``n`` cases in the four reset modes in turn; with ``push``, pushed from -100 to +100 N at 0.3 s (the
    agreement check: many fall), without, unpushed (the timings: every case walks every step, since a
    block of the fused kernel whose cases have all ended stops stepping and would time nothing)."""
    p1 = walker.params_from_config(cfg, xp=np)
    p = engine.batch([p1] * n)
    k = np.arange(n)
    p = p.replace(reset_mode=(k % 4).astype(np.int32),
                  push_force=(np.linspace(-100, 100, n) if push else np.zeros(n)).astype(p.push_force.dtype),
                  push_start=np.full(n, int(round(0.3 / w.dt)), np.int32),
                  push_steps=np.full(n, int(round(0.1 / w.dt)), np.int32),
                  stop_step=np.full(n, 10 ** 8, np.int32))
    return p, engine.init_batch(w, p)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--check-cases", type=int, default=256)
    ap.add_argument("--check-steps", type=int, default=1000)
    ap.add_argument("--batches", type=int, nargs="*", default=[1, 128, 4096, 65536])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--blocks", type=int, nargs="*", default=[None])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--backends", nargs="+", default=["xla", "pallas"])
    ap.add_argument("--out", default=None)
    a = ap.parse_args()

    from mjx_walker import engine
    from mjx_walker.engine.chunk import make_chunk
    from mjx_walker.engine.kernel import default_block, make_fused_chunk
    from mjx_walker.model import walker

    cfg, w, doc = setup(a.config, a.set)
    doc.update(rows=[], errors={})

    def save():
        if a.out:
            with open(a.out, "w") as fh:
                json.dump(doc, fh, indent=1, default=float)

    def build(backend, steps, blk=None):
        if backend == "xla":
            return jax.jit(make_chunk(w, steps))
        return jax.jit(make_fused_chunk(w, steps, block=blk))

    if a.check_cases:
        try:
            p, s = batch_of(w, cfg, a.check_cases, a.check_steps, walker, engine)
            p, s = jax.device_put((p, s))
            ref = build("xla", a.check_steps)(p, s, None)[0]
            t0 = time.perf_counter()
            got = build("pallas", a.check_steps)(p, s, None)[0]
            jax.block_until_ready(got)
            row = {"check": "pallas_vs_xla", "cases": a.check_cases, "steps": a.check_steps,
                   "first_call_s": time.perf_counter() - t0, **agreement(ref, got)}
            doc["rows"].append(row)
            print(json.dumps(row), flush=True)
        except Exception as exc:  # noqa: BLE001 - a failure to lower is a result to report
            doc["errors"]["check"] = f"{type(exc).__name__}: {exc}"[:3000] + "\n" + traceback.format_exc()[-4000:]
            print("check failed:", doc["errors"]["check"][:3000], flush=True)
        save()

    for n in a.batches:
        p, s = batch_of(w, cfg, n, a.steps, walker, engine, push=False)
        p, s = jax.device_put((p, s))
        for backend in a.backends:
            for blk in (a.blocks if backend == "pallas" else [None]):
                key = f"{backend}-{n}-{blk}"
                try:
                    fn = build(backend, a.steps, blk)
                    t0 = time.perf_counter()
                    out = fn(p, s, None)
                    jax.block_until_ready(out)
                    first = time.perf_counter() - t0
                    t0 = time.perf_counter()
                    x = s
                    for _ in range(a.repeats):
                        x = fn(p, x, None)[0]
                    jax.block_until_ready(x)
                    run = (time.perf_counter() - t0) / a.repeats
                except Exception as exc:  # noqa: BLE001
                    doc["errors"][key] = f"{type(exc).__name__}: {exc}"[:3000] + "\n" + traceback.format_exc()[-4000:]
                    print(key, "failed:", doc["errors"][key][:1500], flush=True)
                    save()
                    continue
                walking = int(jnp.sum(x.outcome == 0))  # cases still walking at the end of the timed launches
                row = {"backend": backend, "cases": n, "walking_at_end": walking,
                       "block": blk or (default_block(n) if backend == "pallas" else None),
                       "steps_per_launch": a.steps, "first_call_s": first, "launch_s": run,
                       "us_per_step": 1e6 * run / a.steps, "steps_per_s": n * a.steps / run}
                doc["rows"].append(row)
                print(f"{backend:7s} cases {n:6d} block {str(row['block']):>4s}  first {first:7.2f} s  "
                      f"{row['us_per_step']:9.2f} us/step  {row['steps_per_s'] / 1e6:9.2f} M steps/s", flush=True)
                save()


if __name__ == "__main__":
    main()
