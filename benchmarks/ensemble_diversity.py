"""How far apart are calibrated walkers? Distances in the searched parameters, in units of each bound's range.

For the parameters of a calibration spec (``--spec``): a ``set`` parameter's difference over its bound's
width (hi - lo); a ``scale`` parameter's log ratio of the two walkers' values (of its first key) over
log(hi / lo). A walker pair's distance is the RMS of these over all parameters (0: the same walker; 0.04 is
one sigma0 step of the shipped searches), its largest single difference beside it. A ``scale`` of a list
(a muscle's feedforward pattern) is read as the pattern's RMS. A parameter one of the two walkers lacks (a
walker without a feedforward pattern or a trunk term: the section's defaults, a pattern of zeros) is left out
of that pair's RMS, and ``n_params`` says how many were compared. Prints the distance of each walker from
each ``--ref`` and the pairwise matrix (``pairwise_largest``: each pair's largest single difference); ``--out``
writes them as JSON.

    python benchmarks/ensemble_diversity.py --spec configs/calibration/human_stage2_calibrate.toml \\
        --ref configs/default.toml --ref configs/human_nodelay.toml configs/human_nodelay.toml configs/human_ensemble/*.toml --out FILE
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def coords(spec, d: dict) -> np.ndarray:
    """A walker's searched values in the search's unit coordinates (``ParamSpec.unit`` of the first key's
    value; for a ``scale`` parameter of the absolute value, whose differences are the log ratios above; of a
    list, its RMS). NaN where the walker lacks the key or a scale's value is zero (nothing to scale)."""
    from mjx_walker.config import walker_config as wc

    out = []
    for prm in spec.params:
        try:
            v = wc.get_dotted(d, prm.all_keys[0])
        except wc.ConfigError:
            out.append(np.nan)
            continue
        if isinstance(v, (list, tuple)):
            v = float(np.sqrt(np.mean(np.square(v)))) if len(v) else 0.0
        v = float(v)
        if prm.kind == "set":
            out.append(prm.unit(v))
        else:  # a scale multiplies the value: its log ratio is that of the magnitudes (a sign never changes)
            out.append(np.nan if v == 0 else prm.unit(abs(v)))
    return np.asarray(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", required=True)
    ap.add_argument("--ref", action="append", default=[], help="a walker every other one is measured from (repeatable)")
    ap.add_argument("configs", nargs="+")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    from mjx_walker.config import walker_config as wc
    from mjx_walker.experiments import calibrate

    spec = calibrate.load_spec(a.spec)
    names = list(dict.fromkeys(a.ref + a.configs))
    x = {n: coords(spec, wc.load_dict(n)) for n in names}
    labels = [p.label for p in spec.params]

    def dist(p, q):
        d = x[p] - x[q]
        ok = np.isfinite(d)
        if not ok.any():
            return {"rms": None, "max": None, "max_param": None, "n_params": 0}
        k = int(np.argmax(np.where(ok, np.abs(d), -1.0)))
        return {"rms": float(np.sqrt(np.mean(d[ok] ** 2))), "max": float(abs(d[k])), "max_param": labels[k],
                "n_params": int(ok.sum())}

    doc = {"spec": a.spec, "params": labels, "from_ref": {}, "pairwise": {}}
    for r in a.ref:
        doc["from_ref"][r] = {n: dist(n, r) for n in a.configs if n != r}
        print(f"from {Path(r).stem}:")
        for n, v in doc["from_ref"][r].items():
            print(f"  {Path(n).stem:16s} rms {v['rms']:.3f}  max {v['max']:.3f} ({v['max_param']}; "
                  f"{v['n_params']} of {len(labels)} parameters)")
    cs = list(dict.fromkeys(a.configs))
    print("pairwise rms:", " ".join(f"{Path(n).stem[:10]:>10s}" for n in cs))
    doc["pairwise_largest"] = {}
    for p in cs:
        dp = {q: dist(p, q) for q in cs}
        doc["pairwise"][p] = {q: v["rms"] for q, v in dp.items()}
        doc["pairwise_largest"][p] = {q: {k: v[k] for k in ("max", "max_param")} for q, v in dp.items() if q != p}
        print(f"{Path(p).stem[:16]:16s}", " ".join(f"{doc['pairwise'][p][q]:10.3f}" for q in cs))
    off = [doc["pairwise"][p][q] for i, p in enumerate(cs) for q in cs[i + 1:]]
    if off:
        doc["pairwise_min"], doc["pairwise_max"] = float(min(off)), float(max(off))
        print(f"pairwise rms: min {min(off):.3f}, max {max(off):.3f}")
    if a.out:
        Path(a.out).write_text(json.dumps(doc, indent=1, allow_nan=False))


if __name__ == "__main__":
    main()
