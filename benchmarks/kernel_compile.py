"""How long the fused kernel takes to lower and to compile, and then how fast it runs: one variant a process.

The fused chunk (``sim.backend = "pallas"``) is one Triton kernel holding the whole step; its compile time
(Triton's passes, LLVM, ptxas) grows with the step's length, and a cold ``sweep fig5`` pays it. This
script times, for one variant of the kernel (``--math``, ``--block``, ``--steps``) on the walker of
``--config`` with the fast settings:

1. ``lower_s``: tracing and lowering to the Triton module (``jax.jit(...).lower``);
2. ``compile_s``: XLA's compile of it (``.compile()``: Triton to PTX to a cubin on a GPU);
3. ``first_run_s`` and ``us_per_step`` for ``--cases`` unpushed cases, ``--repeats`` launches;
4. with ``--check-launches``, the agreement with the XLA chunk on the same cases, pushed;

writing the JSON (``--out``) after every stage, so a variant that runs out of time still reports how far
it got. Run several variants as parallel processes (compiles are single-threaded), e.g.
``python benchmarks/kernel_compile.py --math poly --out poly.json``. ``--math libdevice`` is Triton's
own sin / cos / tanh (libdevice); ``poly`` the kernel's branch-free polynomials (``lanes.POLY``).
``--backend xla`` times the XLA chunk the same way, for reference.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--backend", choices=["pallas", "xla"], default="pallas")
    ap.add_argument("--math", choices=["poly", "libdevice"], default="poly")
    ap.add_argument("--block", type=int, default=None)
    ap.add_argument("--steps", type=int, default=1000, help="steps per launch (the kernel's loop)")
    ap.add_argument("--cases", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--check-launches", type=int, default=0,
                    help="then the agreement with the XLA chunk: the same cases pushed at -100..+100 N at 0.3 s "
                         "(the four reset modes in turn), this many launches of both backends")
    ap.add_argument("--constants", choices=("none", "walker", "all"), default="none",
                    help="parameter leaves compiled into the kernel as constants (kernel_sass.py's --constants)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    if a.check_launches and a.constants == "all":
        ap.error("--check-launches with --constants all: the check's cases differ in their pushes and reset modes")

    from fused_step import agreement, batch_of, setup  # this folder's shared setup and check

    from mjx_walker import engine
    from mjx_walker.engine.chunk import make_chunk
    from mjx_walker.engine.kernel import default_block, make_fused_chunk
    from mjx_walker.model import walker

    cfg, w, doc = setup(a.config, a.set)
    doc.update(backend=a.backend, math=a.math if a.backend == "pallas" else None, steps=a.steps, cases=a.cases,
               block=(a.block or default_block(a.cases)) if a.backend == "pallas" else None,
               constants=a.constants if a.backend == "pallas" else None)

    def save(**kw):
        doc.update(kw)
        print(json.dumps(kw), flush=True)
        if a.out:
            with open(a.out, "w") as fh:
                json.dump(doc, fh, indent=1, default=float)

    p1 = walker.params_from_config(cfg, xp=np)
    p = engine.batch([p1] * a.cases)
    p = p.replace(stop_step=np.full(a.cases, 10 ** 8, np.int32))
    s = engine.init_batch(w, p)
    from kernel_sass import constants_of

    consts = constants_of(p, a.constants)  # on the host batch
    p, s = jax.device_put((p, s))
    if a.backend == "xla":
        fn = jax.jit(make_chunk(w, a.steps))
    else:
        fn = jax.jit(make_fused_chunk(w, a.steps, block=a.block, poly_math=a.math == "poly", constants=consts))
    t0 = time.perf_counter()
    lowered = fn.lower(p, s, None)
    save(lower_s=time.perf_counter() - t0, lowered_chars=len(lowered.as_text()))
    t0 = time.perf_counter()
    compiled = lowered.compile()
    save(compile_s=time.perf_counter() - t0)
    t0 = time.perf_counter()
    x = compiled(p, s, None)[0]
    jax.block_until_ready(x)
    save(first_run_s=time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(a.repeats):
        x = compiled(p, x, None)[0]
    jax.block_until_ready(x)
    run = (time.perf_counter() - t0) / a.repeats
    save(launch_s=run, us_per_step=1e6 * run / a.steps, steps_per_s=a.cases * a.steps / run,
         walking_at_end=int(jnp.sum(x.outcome == 0)))
    if a.check_launches and a.backend == "pallas":
        pp, sp = jax.device_put(batch_of(w, cfg, a.cases, a.steps, walker, engine))
        ref_fn = jax.jit(make_chunk(w, a.steps))
        got, ref = sp, sp
        t0 = time.perf_counter()
        for _ in range(a.check_launches):
            got = compiled(pp, got, None)[0]
            ref = ref_fn(pp, ref, None)[0]
        jax.block_until_ready((got, ref))
        save(check_s=time.perf_counter() - t0, check_launches=a.check_launches, **agreement(ref, got))


if __name__ == "__main__":
    main()
