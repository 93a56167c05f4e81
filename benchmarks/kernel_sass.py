"""What the fused kernel's step compiles to, without a GPU: its SASS instructions per step, registers and spills.

The fused chunk (``sim.backend = "pallas"``) is one Triton kernel holding the step loop. On a GPU its time per
step is set by the instructions one step issues and by how long each waits (one warp at batch 1; with 255
registers a thread, at most 8 warps an SM at large batches), so those are what a change to the step's
equations should be judged by before it is timed on a device. This script, on any machine:

1. lowers the chunk for CUDA (``jax.export``, float32, the walker of ``--config`` with the fast settings,
   ``--set`` on top) and keeps the Triton module Pallas hands to XLA;
2. compiles that module with Triton for ``sm_90a`` (the H100 / H200) to PTX and a cubin, and reads the cubin's
   SASS with Triton's bundled ``nvdisasm`` and the registers and spills with its ``ptxas -v``;
3. finds the step loop (the longest backward branch) and counts its instructions, by opcode, and the
   instructions inside it that a forward branch skips (a block-uniform ``lax.cond``: the early-acceptance
   distance, computed only at steps where some case of the block checks it).

It needs the ``triton`` package (``pip install triton``; XLA's own Triton may differ in its passes, so the
counts are Triton's, not necessarily XLA's). Writes the JSON ``--out`` (default
``benchmarks/results/<date>-kernel-sass.json``, rows appended) and prints the row.

    python benchmarks/kernel_sass.py --label landed [--block 32]
"""

from __future__ import annotations

import argparse
import collections
import datetime
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def constants_of(p, which: str) -> dict:
    """The ``constants`` of :func:`make_fused_chunk` for ``--constants``: none, every leaf the cases share
    (``all``), or the walker's own parameters (``walker``: ``programs.walker_leaves``, what the engine
    compiles in)."""
    from mjx_walker.engine.kernel import uniform_leaves
    from mjx_walker.engine.programs import walker_leaves

    return {"none": dict, "all": lambda: uniform_leaves(p), "walker": lambda: walker_leaves(p)}[which]()


def ttir(config, sets, block: int, steps: int, constants: str = "none") -> str:
    """The Triton module (text) of the fused chunk of ``block`` cases, lowered for CUDA on this host."""
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    os.environ["JAX_ENABLE_X64"] = "0"
    import jax
    import numpy as np
    from jax import export
    import jax._src.pallas.triton.pallas_call_registration as registration

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from fused_step import setup  # this folder's walker with the fast settings

    from mjx_walker.engine.kernel import make_fused_chunk
    from mjx_walker.engine.loop import batch, init_batch
    from mjx_walker.model import walker

    asm = []
    lower = registration.lowering.lower_jaxpr_to_triton_module

    def keep(*a, **k):  # the module's text, as Pallas hands it to XLA
        r = lower(*a, **k)
        asm.append(r.module.operation.get_asm(enable_debug_info=False))
        return r

    registration.lowering.lower_jaxpr_to_triton_module = keep
    try:
        cfg, w, _ = setup(config, sets)
        p = batch([walker.params_from_config(cfg, xp=np)] * block)
        s = init_batch(w, p)
        chunk = make_fused_chunk(w, steps, interpret=False, block=block, constants=constants_of(p, constants))
        leaves, tree = jax.tree_util.tree_flatten((p, s, None))
        flat = jax.jit(lambda *xs: jax.tree_util.tree_leaves(chunk(*jax.tree_util.tree_unflatten(tree, xs))))
        export.export(flat, platforms=("cuda",),
                      disabled_checks=[export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")])(*leaves)
    finally:
        registration.lowering.lower_jaxpr_to_triton_module = lower
    if len(asm) != 1:
        raise RuntimeError(f"expected one Triton module, got {len(asm)}")
    return asm[0]


def _instructions(sass: str) -> tuple[list[str], dict]:
    """(opcode per instruction, label -> instruction index) of ``nvdisasm -c`` text."""
    ops, labels = [], {}
    for line in sass.splitlines():
        s = line.strip()
        m = re.match(r"(\.L_x_\d+):", s)
        if m:
            labels[m.group(1)] = len(ops)
        m = re.match(r"/\*[0-9a-f]+\*/\s+(.*?);", s)
        if m:
            body = m.group(1)
            words = body.split()
            op = words[1] if words[0].startswith("@") else words[0]
            target = re.search(r"BRA\s+.*?(\.L_x_\d+)", body)
            ops.append((op.split(".")[0], target.group(1) if target else None))
    return ops, labels


def analyse(sass: str) -> dict:
    ops, labels = _instructions(sass)
    back = [(labels[t], i) for i, (_, t) in enumerate(ops) if t is not None and labels.get(t, len(ops)) < i]
    if not back:
        raise RuntimeError("no loop found in the SASS")
    a, b = max(back, key=lambda x: x[1] - x[0])
    loop = ops[a:b + 1]
    # forward branches inside the loop that skip a long block (a block-uniform cond's body)
    skipped = [labels[t] - (a + k) for k, (_, t) in enumerate(loop)
               if t is not None and labels.get(t, -1) > a + k + 100 and labels[t] <= b]
    count = collections.Counter(op for op, _ in loop)
    total = collections.Counter(op for op, _ in ops)
    return {"sass_total": len(ops), "loop_sass": len(loop), "loop_skippable": skipped,
            "loop_sass_when_skipped": len(loop) - sum(skipped),
            "loop_by_opcode": dict(count.most_common()), "loop_local_loads": count.get("LDL", 0),
            "loop_local_stores": count.get("STL", 0), "kernel_by_opcode": dict(total.most_common(20))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--block", type=int, default=32, help="cases per program (32: one warp, the batch-1 kernel)")
    ap.add_argument("--steps", type=int, default=1000, help="steps per launch")
    ap.add_argument("--constants", choices=("none", "walker", "all"), default="none",
                    help="parameter leaves compiled into the kernel as constants (make_fused_chunk's constants): none, "
                         "the walker's own (all but a sweep's per-case leaves: pushes, reset modes, stop steps, "
                         "acceptance references), or all")
    ap.add_argument("--label", default="", help="what this row measures (e.g. the code version)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    os.environ["TRITON_CACHE_DIR"] = tempfile.mkdtemp(prefix="triton-cache-")  # a fresh cache: the compile is timed
    import triton
    from triton.backends.compiler import GPUTarget

    bin_dir = Path(triton.__file__).parent / "backends" / "nvidia" / "bin"
    t0 = time.perf_counter()
    text = ttir(a.config, a.set, a.block, a.steps, a.constants)
    lower_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "kernel.ttir"
        src.write_text(text)
        t0 = time.perf_counter()
        k = triton.compile(str(src), target=GPUTarget("cuda", 90, 32),
                           options={"num_warps": max(1, a.block // 32), "num_stages": 1})
        compile_s = time.perf_counter() - t0
        ptx, cubin = Path(d) / "k.ptx", Path(d) / "k.cubin"
        ptx.write_text(k.asm["ptx"])
        cubin.write_bytes(k.asm["cubin"])
        info = subprocess.run([str(bin_dir / "ptxas"), "-v", "-arch=sm_90a", str(ptx), "-o", str(Path(d) / "v.cubin")],
                              capture_output=True, text=True, check=True).stderr
        sass = subprocess.run([str(bin_dir / "nvdisasm"), "-c", str(cubin)], capture_output=True, text=True,
                              check=True).stdout
    num = lambda pat: int(re.search(pat, info).group(1)) if re.search(pat, info) else None
    row = {"label": a.label, "date": datetime.datetime.now().isoformat(timespec="seconds"), "block": a.block,
           "steps": a.steps, "constants": a.constants, "config": a.config, "set": a.set, "triton": triton.__version__, "target": "sm_90a",
           "ttir_chars": len(text), "lower_s": lower_s, "triton_compile_s": compile_s,
           "registers": num(r"Used (\d+) registers"), "stack_bytes": num(r"(\d+) bytes stack frame"),
           "spill_store_bytes": num(r"(\d+) bytes spill stores"), "spill_load_bytes": num(r"(\d+) bytes spill loads"),
           **analyse(sass), "command": "python benchmarks/kernel_sass.py " + " ".join(argv or sys.argv[1:])}
    out = Path(a.out) if a.out else Path("benchmarks/results") / f"{datetime.date.today().isoformat()}-kernel-sass.json"
    rows = json.loads(out.read_text()) if out.exists() else []
    rows.append(row)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=1) + "\n")
    show = {k: v for k, v in row.items() if k not in ("loop_by_opcode", "kernel_by_opcode")}
    print(json.dumps(show, indent=1))
    print("loop by opcode:", dict(list(row["loop_by_opcode"].items())[:12]))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
