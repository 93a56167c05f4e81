"""What writing a finished sweep costs on the host: the results file, ``boundaries.csv`` and
``fig5.png`` (the sweep's ``writing`` phase, docs/performance.md), timed on a results file that
exists. Prints a table (best of ``--repeat``) and writes it as JSON.

    python benchmarks/write_results.py runs/fig5/results.nc [--repeat 5] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", help="results.nc files of finished sweeps")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default=None, help="JSON file of the rows")
    a = ap.parse_args(argv)
    from mjx_walker.io import plots, results

    rows = []
    print(f"{'results':40s} {'cases':>7s} {'limits':>6s} {'save s':>7s} {'boundaries s':>12s} {'fig5 s':>7s}")
    with tempfile.TemporaryDirectory() as tmp:
        for path in a.results:
            ds = results.open_results(path).load()
            best = {"save": float("inf"), "boundaries": float("inf"), "fig5": float("inf")}
            for _ in range(a.repeat):
                t0 = time.perf_counter()
                results.save(ds, Path(tmp) / "results.nc")
                t1 = time.perf_counter()
                lim = results.write_boundaries(ds, Path(tmp) / "boundaries.csv")
                t2 = time.perf_counter()
                plots.fig5(ds, Path(tmp) / "fig5.png", lim)
                t3 = time.perf_counter()
                for k, v in zip(best, (t1 - t0, t2 - t1, t3 - t2)):
                    best[k] = min(best[k], v)
            n = int(ds["outcome"].size)
            rows.append(dict(results=str(path), cases=n, limits=2 * len(lim), **{f"{k}_s": v for k, v in best.items()}))
            print(f"{str(path)[-40:]:40s} {n:7d} {2 * len(lim):6d} {best['save']:7.3f} {best['boundaries']:12.3f} "
                  f"{best['fig5']:7.3f}")
    if a.out:
        host = dict(machine=platform.machine(), processor=platform.processor(), cpus=os.cpu_count(),
                    python=sys.version.split()[0])
        Path(a.out).write_text(json.dumps(dict(what="host-side writing of a finished sweep (best of "
                                                    f"{a.repeat})", host=host, rows=rows), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
