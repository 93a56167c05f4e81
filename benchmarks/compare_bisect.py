"""Limit by limit: a boundary-search run (``method = "bisect"``) against a grid run of the same walker,
modes and timings (``python benchmarks/compare_bisect.py GRID_DIR BISECT_DIR --out FILE.json``).

Counts the refined limits that lie inside the grid's bracket (the grid's limit, the next push tried),
below or above it, and the differences refined - grid (the grid's limit is a floor: half its step is
the expected median)."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from mjx_walker.io import results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("grid")
    ap.add_argument("bisect")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    g = results.boundaries(results.open_results(a.grid))
    b = results.boundaries(results.open_results(a.bisect))
    rows, cnt, diffs = [], {"inside_grid_bracket": 0, "below": 0, "above": 0}, []
    for rg, rb in zip(g, b):
        if (rg["mode"], rg["timing_pct"], rg["config"]) != (rb["mode"], rb["timing_pct"], rb["config"]):
            raise SystemExit("the runs have different walkers, modes or timings")
        for s in ("lower", "upper"):
            Lg, Fg, Lb = abs(rg[f"{s}_N"]), abs(rg[f"{s}_fail_N"]), abs(rb[f"{s}_N"])
            k = "inside_grid_bracket" if Lg <= Lb < Fg else ("below" if Lb < Lg else "above")
            cnt[k] += 1
            diffs.append(Lb - Lg)
            rows.append({"config": rg["config"], "mode": rg["mode"], "timing_pct": rg["timing_pct"], "side": s,
                         "grid_N": rg[f"{s}_N"], "grid_fail_N": rg[f"{s}_fail_N"], "bisect_N": rb[f"{s}_N"],
                         "bisect_fail_N": rb[f"{s}_fail_N"], "grid_contiguous": rg[f"{s}_contiguous"],
                         "bisect_contiguous": rb[f"{s}_contiguous"]})
    d = np.asarray(diffs)
    summary = dict(cnt, limits=len(d), median_bisect_minus_grid_N=float(np.median(d)),
                   mean_bisect_minus_grid_N=float(d.mean()), more_than_5N_apart=int((np.abs(d) > 5).sum()),
                   noncontiguous_grid=sum(not r["grid_contiguous"] for r in rows),
                   noncontiguous_bisect=sum(not r["bisect_contiguous"] for r in rows))
    print(json.dumps(summary))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump({"grid": a.grid, "bisect": a.bisect, "summary": summary, "rows": rows}, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
