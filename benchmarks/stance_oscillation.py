"""Does the stance foot rock in its horizontal ground springs? Read from a walk's trajectory.

From ``trajectory.npz`` of ``mjx-walker walk`` (no reset): the right foot's mean stance horizontal GRF
over the last ``--strides`` strides (61 samples from heel contact to toe-off), its extremes and sign
changes; and, over the stance of the third-last stride, the heel's fore-aft displacement from its
position at heel contact while it is below ground, and its correlation with F_x (an anchored spring
gives F_x = -k_x dx: a correlation near -1). Prints a JSON line; ``--out`` writes it.

    mjx-walker walk --config configs/human.toml --reset none --seconds 20 --out runs/walk_human --no-figures
    python benchmarks/stance_oscillation.py runs/walk_human/trajectory.npz --out FILE
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trajectory")
    ap.add_argument("--strides", type=int, default=7)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    z = np.load(a.trajectory, allow_pickle=True)
    t, bw = z["t"], float(z["body_weight_N"])
    fx = z["grf"][:, 0, 0] / bw
    heel = z["heel"][:, 0]
    hc, to = z["right_hc_t"], z["right_to_t"]
    curves = []
    for h in hc[-a.strides - 1:-1]:
        off = to[to > h]
        if off.size:
            curves.append(np.interp(np.linspace(h, off[0], 61), t, fx))
    c = np.mean(curves, 0)
    sign = np.sign(c[np.abs(c) > 0.02])
    h = hc[-3]
    off = to[to > h][0]
    idx = np.nonzero((t >= h) & (t <= off))[0]
    down = idx[heel[idx, 1] < 0]
    dx = 1000.0 * (heel[down, 0] - heel[idx[0], 0])
    row = {"trajectory": a.trajectory, "strides": len(curves),
           "mean_stance_fx_bw": [round(float(x), 3) for x in c],
           "fx_min_bw": float(c.min()), "fx_max_bw": float(c.max()),
           "sign_changes": int(np.sum(sign[1:] != sign[:-1])),
           "heel_down_samples": int(down.size), "heel_dx_mm": [float(dx.min()), float(dx.max())],
           "corr_heel_dx_fx": float(np.corrcoef(dx, fx[down])[0, 1])}
    print(json.dumps({k: v for k, v in row.items() if k != "mean_stance_fx_bw"}))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(row, fh, indent=1)


if __name__ == "__main__":
    main()
