"""What ran beside what in a finished sweep (issue 8): print the timeline a sweep keeps in its
results (``timeline``, s after the sweep's start): every program lowering and compile, the steady
states' and the rollout's chunks (batch, and the wall since the previous chunk's end: the first chunk's
holds its compile wait), and the lowerings and compiles each chunk overlapped.

    python benchmarks/sweep_timeline.py OUT_DIR [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def overlaps(a0: float, a1: float, events) -> list[str]:
    return [f"{e[5]}:{e[0]}({e[1]})" for e in events if e[2] < a1 and e[3] > a0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--out", default=None, help="JSON file of the chunk rows")
    a = ap.parse_args(argv)
    from mjx_walker.io import results

    ds = results.open_results(Path(a.out_dir) / "results.nc")
    tl = json.loads(ds.attrs.get("timeline", "{}"))
    if not tl:
        print("no timeline in these results (made before version 0.4.4?)")
        return 1
    ev = tl.get("programs", [])
    print(f"sweep wall {float(ds.attrs['wall_s']):.3f} s; prepare {float(ds.attrs['prepare_s']):.3f} s "
          f"(lowering on the caller {float(ds.attrs.get('prepare_compile_s', 0)):.3f} s)")
    print(f"{'program':>22s} {'start':>8s} {'end':>8s} {'s':>7s}  thread")
    for what, n, t0, t1, th, whose in ev:
        print(f"{whose + ' ' + what + ' ' + str(n):>22s} {t0:8.3f} {t1:8.3f} {t1 - t0:7.3f}  {th}")
    rows = []
    for part in ("steady", "rollout"):
        if f"{part}_start_s" not in tl:
            continue
        ends, batch = tl[f"{part}_chunk_end_s"], tl[f"{part}_batch"]
        starts = [tl[f"{part}_start_s"]] + ends[:-1]
        print(f"\n{part}: starts {tl[f'{part}_start_s']:.3f} s, {len(ends)} chunks")
        print(f"{'chunk':>5s} {'batch':>6s} {'start':>8s} {'wall s':>7s}  beside   (wall: since the previous chunk's end)")
        for i, (t0, t1, b) in enumerate(zip(starts, ends, batch)):
            beside = overlaps(t0, t1, ev)
            rows.append(dict(part=part, chunk=i, batch=b, start_s=t0, wall_s=t1 - t0, beside=beside))
            print(f"{i:5d} {b:6d} {t0:8.3f} {t1 - t0:7.3f}  {' '.join(beside)}")
    if a.out:
        Path(a.out).write_text(json.dumps(dict(timeline=tl, chunks=rows), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
