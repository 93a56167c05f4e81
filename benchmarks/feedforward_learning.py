"""Can a delay-carrying walker's feedforward pattern be learned on the walker itself? (docs/findings.md, Section 7)

One iteration: walk the walker 20 s without reset (``mjx-walker walk``, CPU float64), recompute at every
recorded sample of its last 10 s the command it would learn from, fit that by least squares in the
pattern's Fourier basis, and move the pattern ``--gamma`` of the way toward it:

- ``--target command``: the command the walker walked with, clip((1 - share) u_ff + share u_fb) (at the
  fixed point the pattern equals the command, so eq. 5's term equals the pattern: small tracking error);
- ``--target eq5``: eq. 5's full-gain command clip(u_fb) at the states walked (the same fixed point, a
  larger step).

Both are ``walker.excitation`` at the recorded (undelayed) states (``feedforward.excitation_at``). Prints one row per iteration (outcome, fall
time, joint RMS) and stops at the first fall; writes every iteration's config and a JSON of the rows.

    python benchmarks/feedforward_learning.py --config configs/calibration/human_feedforward_delays_stage2_best.toml \\
        --target command --gamma 1.0 --iterations 3 --out runs/ff-learn-command
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--target", choices=("command", "eq5"), required=True)
    ap.add_argument("--gamma", type=float, required=True, help="step toward the target, (0, 1]")
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--out", required=True, help="folder for the iterations' walks, configs and rows.json")
    a = ap.parse_args()
    if not 0 < a.gamma <= 1:
        raise SystemExit(f"--gamma {a.gamma}: allowed (0, 1]")
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from mjx_walker.cli import main as cli
    from mjx_walker.config import walker_config as wc
    from mjx_walker.experiments.feedforward import basis, excitation_at
    from mjx_walker.model import walker

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = Path(a.config)
    rows = []
    for k in range(a.iterations):
        run = out / f"walk{k}"
        if cli(["walk", "--config", str(cfg_path), "--reset", "none", "--seconds", "20", "--out", str(run),
                "--no-figures", "--quiet"]) != 0:
            raise SystemExit(f"walk {k} failed")
        m = json.loads((run / "metrics.json").read_text())
        rows.append({"iteration": k, "config": str(cfg_path), "outcome": m["outcome"], "seconds": m["seconds"],
                     "rms_deg": m["rms_deg"], "duty_factor": m["duty_factor"], "grf_peaks_bw": m.get("grf_peaks_bw")})
        print(json.dumps(rows[-1]))
        if m["outcome"] != "walking" or k == a.iterations - 1:
            break
        raw = wc.load_dict(cfg_path)
        cfg = wc.config_from_dict(raw)
        d = np.load(run / "trajectory.npz")
        keep = d["t"] >= d["t"][-1] - 10.0
        # the walker's own command (its share) or eq. 5's (share 1) at the states walked
        target = excitation_at(cfg, d["qpos"][keep], d["qvel"][keep], d["phi"][keep],
                               share=None if a.target == "command" else 1.0).reshape(-1, 9)
        phi = d["phi"][keep].reshape(-1)
        X = basis(phi, cfg.feedforward.harmonics)
        coef = walker.feedforward_coef(cfg.feedforward)
        ff = X @ coef
        delta, *_ = np.linalg.lstsq(X, target - np.clip(ff, 0, 1), rcond=None)
        rows[-1]["mean_abs_target_minus_pattern"] = float(np.abs(target - np.clip(ff, 0, 1)).mean())
        new = coef + a.gamma * delta
        for i, name in enumerate(wc.MUSCLES):
            raw["feedforward"][name] = [float(c) for c in new[:, i]]
        wc.config_from_dict(raw)
        cfg_path = out / f"config{k + 1}.toml"
        cfg_path.write_text(wc.dumps_toml(raw))
    (out / "rows.json").write_text(json.dumps({"target": a.target, "gamma": a.gamma, "rows": rows}, indent=1))
    print(f"wrote {out / 'rows.json'}")


if __name__ == "__main__":
    main()
