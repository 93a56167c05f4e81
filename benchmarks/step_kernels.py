"""Kernels per step: compile one vmapped step of the default walker and count the operations of the
optimized program that launch work on the device (fusions, library calls, copies, loops), the per-step
latency floor of a small batch being about that count times a launch.

    python benchmarks/step_kernels.py [--batch 1024] [--set KEY=VALUE ...] [--out FILE.json] [--hlo FILE.txt]
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import sys
import time

import jax
import numpy as np

from mjx_walker.config import walker_config as config
from mjx_walker import engine
from mjx_walker.model import walker
from mjx_walker.model.step import step

NOT_KERNELS = {"parameter", "tuple", "get-tuple-element", "bitcast", "constant", "after-all", "partition-id",
               "replica-id", "opt-barrier", "copy-start", "copy-done"}


def count(text: str) -> collections.Counter:
    """Top-level instructions of the ENTRY computation, by opcode (kernel-launching ones only)."""
    entry = re.search(r"^ENTRY .*?\{\n(.*?)^\}", text, re.S | re.M)
    c = collections.Counter()
    for line in (entry.group(1) if entry else "").splitlines():
        _, sep, rhs = line.partition(" = ")
        if not sep:
            continue
        if rhs.startswith("("):  # a tuple type: skip to its closing parenthesis
            depth = 0
            for i, ch in enumerate(rhs):
                depth += (ch == "(") - (ch == ")")
                if depth == 0:
                    rhs = rhs[i + 1:]
                    break
        else:
            rhs = rhs.split(" ", 1)[1] if " " in rhs else ""
        m = re.match(r"\s*([\w\-]+)\(", rhs)
        if m and m.group(1) not in NOT_KERNELS:
            c[m.group(1)] += 1
    return c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", default=None)
    ap.add_argument("--hlo", default=None, help="also write the optimized program (text) here")
    a = ap.parse_args(argv)
    cfg = config.load_config(None, dict(config.parse_override(x) for x in a.set))
    w = walker.make_walker(cfg)
    p = engine.batch([walker.params_from_config(cfg, xp=np)] * a.batch)
    s = engine.init_batch(w, p)
    f = jax.jit(jax.vmap(lambda q, x: step(w, q, x)))
    t0 = time.perf_counter()
    compiled = f.lower(p, s).compile()
    t_c = time.perf_counter() - t0
    text = compiled.as_text()
    c = count(text)
    if a.hlo:
        with open(a.hlo, "w") as fh:
            fh.write(text)
    f(p, s)  # warm
    n = 200
    t0 = time.perf_counter()
    x = s
    for _ in range(n):
        x = compiled(p, x)
    jax.block_until_ready(x)
    t_step = (time.perf_counter() - t0) / n
    row = {"device": str(jax.devices()[0]), "batch": a.batch, "kernels_per_step": sum(c.values()),
           "by_opcode": dict(c.most_common()), "step_ms_host_loop": 1e3 * t_step, "compile_s": t_c, "set": a.set}
    print(json.dumps(row, indent=1))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(row, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
