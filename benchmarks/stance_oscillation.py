"""Does the stance foot rock in its horizontal ground springs? Read from a walk's trajectory.

From ``trajectory.npz`` of ``mjx-walker walk`` (no reset): the right foot's mean stance horizontal GRF
over the last ``--strides`` strides (sampled from heel contact to toe-off as the gait metric samples it),
its extremes and sign changes (``analysis.gait.sign_phases``, as the horizontal-GRF bar counts them); and, over the stance of the third-last stride, the heel's fore-aft displacement from its
position at heel contact while it is below ground, and its correlation with F_x (an anchored spring
gives F_x = -k_x dx: a correlation near -1). Prints a JSON line; ``--out`` writes it.

    mjx-walker walk --config configs/human_nodelay.toml --reset none --seconds 20 --out runs/walk_human --no-figures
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
    from mjx_walker.analysis import gait

    z = np.load(a.trajectory, allow_pickle=True)
    t, bw = z["t"], float(z["body_weight_N"])
    fx = z["grf"][:, 0, 0] / bw
    heel = z["heel"][:, 0]
    hc, to = z["right_hc_t"], z["right_to_t"]
    # the gait metric's stance curve and sign count (analysis.gait), on the trajectory's time base
    stances = [(h, to[to > h][0]) for h in hc[-a.strides - 1:-1] if np.any(to > h)]
    c = gait.resample_cycles({"step": t}, fx, stances, gait.STANCE_POINTS).mean(0)
    h = hc[-3]
    off = to[to > h][0]
    idx = np.nonzero((t >= h) & (t <= off))[0]
    down = idx[heel[idx, 1] < 0]
    dx = 1000.0 * (heel[down, 0] - heel[idx[0], 0])
    row = {"trajectory": a.trajectory, "strides": len(stances),
           "mean_stance_fx_bw": [round(float(x), 3) for x in c],
           "fx_min_bw": float(c.min()), "fx_max_bw": float(c.max()),
           "sign_changes": max(0, len(gait.sign_phases(c)) - 1),
           "heel_down_samples": int(down.size), "heel_dx_mm": [float(dx.min()), float(dx.max())],
           "corr_heel_dx_fx": float(np.corrcoef(dx, fx[down])[0, 1])}
    print(json.dumps({k: v for k, v in row.items() if k != "mean_stance_fx_bw"}))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(row, fh, indent=1)


if __name__ == "__main__":
    main()
