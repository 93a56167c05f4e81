"""Stride durations after a push, from `mjx-walker response` runs (their response.json files).

For each run and each pushed case: the right-foot stride durations from the steady heel contact on
(stride 1 holds the push), beside the unpushed walker's, and their differences, and the contacts'
shifts against the unpushed walker's. The paper (Fig. 6, +60 N at 30 % with both resets): "the next
foot contact advances and the one after is delayed", read two ways: on the strides (stride 1 shorter,
stride 2 longer: ``advance_then_delay``) and on the contacts (the next early, the one after late
against the unpushed walker: ``early_then_late``). Prints a table and writes it as CSV and JSON (``--out`` stem).

    python benchmarks/stride_durations.py runs/resp-*/response.json --out docs/results/strides
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

N_STRIDES = 4


def strides(times) -> np.ndarray:
    """Durations between consecutive right heel contacts (s), the first N_STRIDES."""
    t = np.asarray([x for x in times if x is not None], float)
    return np.diff(t)[:N_STRIDES]


def rows_of(doc: dict, label: str) -> list[dict]:
    out = []
    for c in doc["cases"]:
        sp, su = strides(c["contact_times_s"]), strides(c["unpushed_contact_times_s"])
        n = min(len(sp), len(su))
        out.append({"walker": label, "reset": doc["reset"], "magnitude_N": c["magnitude_N"], "timing_pct": c["timing_pct"],
                    "outcome": c["outcome"], "cycle_s": c["cycle_s"],
                    "strides_s": [round(float(x), 4) for x in sp], "unpushed_strides_s": [round(float(x), 4) for x in su],
                    "change_s": [round(float(a - b), 4) for a, b in zip(sp[:n], su[:n])],
                    # the paper's +push description: stride 1 shorter (next contact advanced), stride 2 longer
                    "advance_then_delay": bool(n >= 2 and sp[0] < su[0] and sp[1] > su[1]),
                    # the same read on the contacts themselves: the next one early, the one after late
                    "contact_shift_ms": [round(1000 * float(x), 1) for x in c["contact_shift_s"][:N_STRIDES]],
                    "early_then_late": bool(len(c["contact_shift_s"]) >= 2 and c["contact_shift_s"][0] < 0
                                            and c["contact_shift_s"][1] > 0)})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("responses", nargs="+", help="response.json files")
    ap.add_argument("--out", required=True, help="output stem: STEM.csv and STEM.json")
    a = ap.parse_args()
    rows = []
    for f in a.responses:
        doc = json.loads(Path(f).read_text())
        rows += rows_of(doc, Path(doc["config"]).stem)
    print(f"{'walker':10s} {'push':>7s} {'outcome':9s} {'strides after the push (s)':34s} {'change vs unpushed (ms)':30s} {'contact shift (ms)':26s} strides / contacts")
    for r in rows:
        print(f"{r['walker']:10s} {r['magnitude_N']:+6.0f}N {r['outcome']:9s} {' '.join(f'{x:.3f}' for x in r['strides_s']):34s} "
              f"{' '.join(f'{1000 * x:+5.0f}' for x in r['change_s']):30s} {' '.join(f'{x:+5.0f}' for x in r['contact_shift_ms']):26s} "
              f"{r['advance_then_delay']} / {r['early_then_late']}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1))
    with open(out.with_suffix(".csv"), "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["walker", "reset", "magnitude_N", "timing_pct", "outcome"] + [f"stride{k + 1}_s" for k in range(N_STRIDES)]
                   + [f"unpushed{k + 1}_s" for k in range(N_STRIDES)] + [f"change{k + 1}_ms" for k in range(N_STRIDES)]
                   + [f"shift{k + 1}_ms" for k in range(N_STRIDES)] + ["advance_then_delay", "early_then_late"])
        for r in rows:
            pad = lambda v: list(v) + [""] * (N_STRIDES - len(v))
            w.writerow([r["walker"], r["reset"], r["magnitude_N"], r["timing_pct"], r["outcome"], *pad(r["strides_s"]),
                        *pad(r["unpushed_strides_s"]), *pad([round(1000 * x, 1) for x in r["change_s"]]),
                        *pad(r["contact_shift_ms"]), int(r["advance_then_delay"]), int(r["early_then_late"])])
    print(f"wrote {out.with_suffix('.csv')} and {out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
