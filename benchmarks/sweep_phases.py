"""Where a sweep's wall time goes: run a sweep ``--runs`` times in fresh processes against one persistent
compile cache (the first run fills it: cold; the others find it: warm) and print, per run, the wall of
``sweep.run`` and its phases (before the steady states, the steady states and their compile wait, the
rollout and its stepping, writing). Float32, as on a GPU.

    python benchmarks/sweep_phases.py [--sweep smoke] [--set sim.dynamics=planar ...] [--runs 4] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

PHASES = ("prepare_s", "steady_call_s", "steady_wall_s", "steady_compile_s", "rollout_wall_s", "run_s", "compile_s")

CHILD = r"""
import json, os, shutil, sys, time
import jax
jax.config.update("jax_enable_x64", False)
os.environ["MJX_WALKER_CACHE_DIR"] = sys.argv[1]
from mjx_walker import cli, sweep
cli._compile_cache()  # the CLI's persistent cache, as a sweep from the command line has it
sw = sweep.load(sweep.resolve_sweep(sys.argv[2]), overrides=json.loads(sys.argv[3]))
shutil.rmtree(sys.argv[4], ignore_errors=True)
t = time.perf_counter()
ds = sweep.run(sw, sys.argv[4], progress_bar=False)
wall = time.perf_counter() - t
row = {k: float(ds.attrs[k]) for k in json.loads(sys.argv[5])}
row.update(wall_s=wall, write_s=wall - float(ds.attrs["wall_s"]))
print("ROW", json.dumps(row))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default="smoke")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error(f"--runs {a.runs}: must be at least 1")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.runs):
            out = subprocess.run([sys.executable, "-c", CHILD, os.path.join(tmp, "xla"), a.sweep, json.dumps(a.set),
                                  os.path.join(tmp, "run"), json.dumps(PHASES)], capture_output=True, text=True)
            line = [x for x in out.stdout.splitlines() if x.startswith("ROW ")]
            if out.returncode or not line:
                sys.stderr.write(out.stderr[-3000:])
                return 1
            row = dict(json.loads(line[0][4:]), run=i + 1, cache="cold" if i == 0 else "warm")
            rows.append(row)
    cols = ["run", "cache", "wall_s"] + list(PHASES) + ["write_s"]
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(str(r[c]) if isinstance(r[c], (int, str)) else f"{r[c]:.2f}" for c in cols))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump({"sweep": a.sweep, "set": a.set, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
