"""Does Pallas lower here, on which GPU backend, and how fast is a fused many-steps-per-launch kernel?

A probe for the fused walker step (one kernel for the whole step, K steps per launch, the state held
on chip). It does not run the walker: it runs a stand-in step of the same shape -- F scalar state
fields per case in structure-of-arrays layout (each field a vector over a block of cases), about
15 kFLOP of element-wise arithmetic per case and step (sin, cos, where, products coupling the fields,
as the walker's unrolled formulas do) -- three ways:

- ``xla``: ``jax.jit`` of a ``lax.fori_loop`` over the vmapped step (what the engine does today);
- ``triton``: ``pl.pallas_call`` with the Triton backend, one program per block of ``--block`` cases,
  a ``fori_loop`` of K steps inside the kernel;
- ``mosaic``: the same kernel on the Mosaic GPU backend, if it lowers;
- on a CPU, ``interpret``: the Pallas kernel in interpret mode, checked equal to ``xla``.

Prints a table (backend, cases, steps per launch, us per step, steps/s) and writes it as JSON:
``python benchmarks/pallas_probe.py --out pallas_probe.json``.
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
from jax.experimental import pallas as pl

F = 32  # state fields per case
INNER = 15  # coupled updates per field and step: about F * INNER * 30 = 15 kFLOP a step
DT = 1e-3


def step_fields(xs: list) -> list:
    """One stand-in step on a list of F field arrays (any common shape): each field relaxes toward a
    nonlinear function of its neighbours (stable for DT = 1e-3)."""
    def body(r, xs):
        new = []
        for i in range(F):
            a, b, c = xs[i - 1], xs[i], xs[(i + 1) % F]
            f = jnp.sin(a + 0.1 * r.astype(a.dtype)) * jnp.cos(c) - 0.5 * b + 0.01 * a * c
            f = jnp.where(b > 1.0, f - 0.2 * (b - 1.0), f)
            new.append(b + DT * f)
        return tuple(new)
    # the INNER updates as a loop (a small program: the walker's step is one body of about this size)
    return list(jax.lax.fori_loop(0, INNER, body, tuple(xs)))


def xla_runner(n: int, k: int):
    """(B, F) -> (B, F): K steps of every case, the engine's way (fori_loop over vmapped steps)."""
    def one(x):
        return jnp.stack(step_fields([x[i] for i in range(F)]))

    @jax.jit
    def run(x):
        return jax.lax.fori_loop(0, k, lambda _, y: jax.vmap(one)(y), x)
    return run


def pallas_runner(n: int, k: int, block: int, backend: str | None, interpret: bool = False):
    """(F, B) -> (F, B): one program per block of cases, K steps inside the kernel."""
    def kernel(x_ref, o_ref):
        xs = [x_ref[i, :] for i in range(F)]
        xs = jax.lax.fori_loop(0, k, lambda _, ys: tuple(step_fields(list(ys))), tuple(xs))
        for i in range(F):
            o_ref[i, :] = xs[i]

    kw = {}
    if backend is not None:
        kw["compiler_params"] = _params(backend)
    spec = pl.BlockSpec((F, block), lambda j: (0, j))
    call = pl.pallas_call(kernel, out_shape=jax.ShapeDtypeStruct((F, n), jnp.float32), grid=(n // block,),
                          in_specs=[spec], out_specs=spec, interpret=interpret, **kw)
    return jax.jit(call)


def _params(backend: str):
    if backend == "triton":
        from jax.experimental.pallas import triton as pltriton
        return pltriton.CompilerParams(num_warps=4, num_stages=1)
    from jax.experimental.pallas import mosaic_gpu as plgpu
    return plgpu.CompilerParams()


def _time(fn, x, repeats: int) -> float:
    y = fn(x)
    jax.block_until_ready(y)  # compile and warm up
    t0 = time.perf_counter()
    for _ in range(repeats):
        y = fn(y)
    jax.block_until_ready(y)
    return (time.perf_counter() - t0) / repeats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, nargs="+", default=[128, 65536])
    ap.add_argument("--steps", type=int, nargs="+", default=[1, 100, 1000])
    ap.add_argument("--block", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    gpu = jax.devices()[0].platform == "gpu"
    rows, errors = [], {}
    rng = np.random.default_rng(0)
    for n in a.cases:
        x_bf = jnp.asarray(rng.uniform(-1, 1, (n, F)), jnp.float32)
        x_fb = x_bf.T
        for k in a.steps:
            runs = {"xla": (xla_runner(n, k), x_bf)}
            if gpu:
                for be in ("triton", "mosaic"):
                    runs[be] = (pallas_runner(n, k, a.block, be), x_fb)
            else:
                runs["interpret"] = (pallas_runner(n, k, a.block, None, interpret=True), x_fb)
            for name, (fn, x) in runs.items():
                if name in errors:
                    continue
                try:
                    sec = _time(fn, x, a.repeats if (gpu or n * k <= 128 * 100) else 1)
                except Exception as exc:  # noqa: BLE001 (a backend that does not lower is a result)
                    errors[name] = f"{type(exc).__name__}: {exc}"[:2000] + "\n" + traceback.format_exc()[-3000:]
                    print(f"{name}: failed: {errors[name].splitlines()[0]}", flush=True)
                    continue
                rows.append({"backend": name, "cases": n, "steps_per_launch": k, "us_per_step": 1e6 * sec / k,
                             "steps_per_s": n * k / sec})
                r = rows[-1]
                print(f"{name:10s} cases {n:6d}  K {k:5d}  {r['us_per_step']:10.2f} us/step  "
                      f"{r['steps_per_s'] / 1e6:10.2f} M steps/s", flush=True)
        if not gpu and n <= 256:  # the interpret-mode kernel computes what the XLA loop computes
            k = 10
            ref = xla_runner(n, k)(x_bf)
            got = pallas_runner(n, k, a.block, None, interpret=True)(x_fb).T
            err = float(jnp.max(jnp.abs(ref - got)))
            print(f"interpret vs xla, {n} cases, {k} steps: max |diff| = {err:.2e}")
            rows.append({"check": "interpret_vs_xla", "cases": n, "steps": k, "max_abs_diff": err})
    doc = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "host": platform.node(),
           "fields": F, "inner": INNER, "block": a.block, "rows": rows, "errors": errors}
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(doc, fh, indent=1)


if __name__ == "__main__":
    main()
