"""The paper's three Fig. 5 findings, tested on a sweep's results (its ``results.nc``, or its ``boundaries.csv``).

For each walker (each ``config`` and walker-axis value of a results file) and each push timing:

- (a) contact reset widens the backward limit: gain_a(t) = lower_none(t) - lower_contact(t) (N; > 0: wider);
- (b) foot-off reset widens the forward limit: gain_b(t) = upper_off(t) - upper_none(t);
- (c) both resets widen both: gain_c_back(t) = lower_none(t) - lower_both(t) and
  gain_c_fwd(t) = upper_both(t) - upper_none(t).

A finding *holds* for a walker when its gain is positive on average over the timings and at more
timings than it is negative (ties: it does not hold). (c) needs both of its sides. Walkers whose
unpushed gait failed in any of the compared modes (``baseline_ok = 0``) are reported but not judged.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from mjx_walker.io import results


def _judge(gain: np.ndarray) -> dict:
    g = np.asarray(gain, float)
    pos, neg = int(np.sum(g > 0)), int(np.sum(g < 0))
    return {"mean_N": float(np.mean(g)), "timings_wider": pos, "timings_narrower": neg, "timings": int(g.size),
            "holds": bool(np.mean(g) > 0 and pos > neg)}


def table(ds) -> list[dict]:
    """One row per walker: the three findings with their average gains and timing counts."""
    keys = [d for d in ds["outcome"].dims if d not in ("mode", "timing_pct", "magnitude_N")]
    return table_of_limits(results.boundaries(ds), keys)


def read_boundaries(path) -> tuple[list[dict], list[str]]:
    """``boundaries.csv`` (as the sweep writes it) as :func:`table_of_limits`'s rows and walker keys: every
    column but ``mode``, ``timing_pct`` and the limits' own (walker axes before ``mode``, push axes after it).
    Key values stay strings; limits found by bisection come back at the file's 6 significant digits."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        cols = list(reader.fieldnames or [])
        if not {"mode", "timing_pct", "lower_N", "upper_N", "baseline_ok"} <= set(cols):
            raise ValueError(f"{path}: no mode, timing_pct, lower_N, upper_N or baseline_ok column; not a sweep's "
                             "boundaries.csv")
        keys = [c for c in cols if c == "config" or c not in results.BOUNDARY_COLUMNS]
        rows = []
        for r in reader:
            row = dict(r)
            row.update(timing_pct=float(r["timing_pct"]), lower_N=float(r["lower_N"]), upper_N=float(r["upper_N"]),
                       baseline_ok=r["baseline_ok"] == "True")
            rows.append(row)
    return rows, keys


def table_of_limits(rows: list[dict], keys: list[str]) -> list[dict]:
    """:func:`table` from the limits themselves (``limits.boundaries``' rows or :func:`read_boundaries`'),
    ``keys``: the columns that name a walker."""
    modes = set(str(r["mode"]) for r in rows)
    need = {"none", "contact", "off", "both"}
    if not need <= modes:
        raise ValueError(f"the findings compare all four reset modes; this results file has {sorted(modes)}")
    walkers: dict[tuple, dict] = {}
    for r in rows:
        walkers.setdefault(tuple(r[k] for k in keys), {}).setdefault(r["mode"], []).append(r)
    out = []
    for wkey, by_mode in walkers.items():
        lim = {m: sorted(rr, key=lambda r: r["timing_pct"]) for m, rr in by_mode.items()}
        lo = {m: np.array([r["lower_N"] for r in rr]) for m, rr in lim.items()}
        up = {m: np.array([r["upper_N"] for r in rr]) for m, rr in lim.items()}
        ok = all(all(r["baseline_ok"] for r in lim[m]) for m in need)
        a = _judge(lo["none"] - lo["contact"])
        b = _judge(up["off"] - up["none"])
        cb, cf = _judge(lo["none"] - lo["both"]), _judge(up["both"] - up["none"])
        row = dict(zip(keys, wkey))
        row.update(baseline_ok=ok, a=a, b=b, c_backward=cb, c_forward=cf,
                   c_holds=bool(cb["holds"] and cf["holds"]),
                   mean_limits_N={m: [float(lo[m].mean()), float(up[m].mean())] for m in sorted(need)})
        out.append(row)
    return out


def markdown(rows: list[dict]) -> str:
    """The findings table as Markdown (one row per walker, then the count over walkers)."""
    head = ("| walker | (a) contact reset, backward: mean gain N (timings wider/narrower) | (b) foot-off reset, "
            "forward | (c) both resets, backward / forward | baseline ok |")
    lines = [head, "|---|---|---|---|---|"]
    f = lambda j: f"{'holds' if j['holds'] else 'fails'}: {j['mean_N']:+.1f} ({j['timings_wider']}/{j['timings_narrower']} of {j['timings']})"
    for r in rows:
        name = ", ".join(f"{k}={v}" for k, v in r.items() if k not in ("baseline_ok", "a", "b", "c_backward",
                                                                          "c_forward", "c_holds", "mean_limits_N"))
        lines.append(f"| {name} | {f(r['a'])} | {f(r['b'])} | {'holds' if r['c_holds'] else 'fails'}: "
                     f"{r['c_backward']['mean_N']:+.1f} / {r['c_forward']['mean_N']:+.1f} | {r['baseline_ok']} |")
    judged = [r for r in rows if r["baseline_ok"]]
    n = len(judged)
    lines.append(f"| **walkers where it holds (of {n} judged)** | {sum(r['a']['holds'] for r in judged)} | "
                 f"{sum(r['b']['holds'] for r in judged)} | {sum(r['c_holds'] for r in judged)} | |")
    return "\n".join(lines)


def write(run_dir) -> list[dict]:
    """``findings.json`` and ``findings.md`` in a sweep's run directory, from its ``results.nc``, or where
    that is not there (a map copied without its large results file) from its ``boundaries.csv``."""
    d = Path(run_dir)
    if not (d / "results.nc").exists() and (d / "boundaries.csv").exists():
        rows = table_of_limits(*read_boundaries(d / "boundaries.csv"))
    else:
        rows = table(results.open_results(d))
    (d / "findings.json").write_text(json.dumps(rows, indent=2, default=float) + "\n")
    (d / "findings.md").write_text(markdown(rows) + "\n")
    return rows
