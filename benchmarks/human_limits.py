"""How far a calibrated walker's ground and neural delays can be pushed before it misses the gait bars.

Runs ``mjx-walker modes`` (every reset mode, ``--settle`` s without reset, then ``--seconds`` counted,
the delays and activation dynamics acting from the start) on one walker for each setting below, all
in one batched rollout, and prints one row per setting: seconds walked per mode, whether every gait
bar (``calibrate.GAIT_BARS``) is met in every mode, and the horizontal-GRF bars per mode. Writes the
rows as JSON and CSV (``--out`` stem).

Settings: the config as it is; stick/slip friction (mu_s, mu_k) lowered in steps of 0.1 with
mu_k = mu_s - 0.1; the proprioceptive and the motor delay raised alone (1, 2, 3, 5 ms); the foot-contact
delay raised to 40 and 60 ms; slower activation dynamics (20 / 80 ms).

    python benchmarks/human_limits.py --config configs/human_nodelay.toml --out docs/results/human_cpu_f64/limits

``--grid feedforward``: instead, a walker with a feedforward pattern (``[feedforward]``) at feedback
shares 1, 0.7, 0.5 and 0.3, each without delay, with a proprioceptive delay of 5, 10 or 20 ms, a
motor delay of 10 ms, and both 20 / 10 ms:

    python benchmarks/human_limits.py --grid feedforward --config configs/calibration/human_feedforward_s050.toml \
        --seconds 20 --out docs/results/human_cpu_f64/feedforward_limits

``--grid beyond``: for a walker that already carries the human delays, lower friction (0.7 / 0.6 to 0.3 / 0.2),
longer proprioceptive (25, 30, 40 ms), motor (15, 20 ms) and contact (40, 60 ms) delays, slower activation:

    python benchmarks/human_limits.py --grid beyond --config configs/calibration/human_feedforward_delays_stage2_best.toml \
        --out docs/results/human_delays_feedforward/limits

``--grid loops``: for a walker with per-loop delays (``delays.*_loop_ms``) and the trunk-pitch term (``[trunk]``):
the term switched off, the hip, knee and ankle loops at 10, 20 and 40 ms (twice Geyer & Herr's) alone and together, a motor delay on top, the uniform human
delays (20 / 10 ms) in place of the loops, lower friction, a 40 ms contact delay, slower activation:

    python benchmarks/human_limits.py --grid loops --config configs/human.toml \
        --out docs/results/human_delays_trunk/limits
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import tempfile
from pathlib import Path

SETTINGS = [("as calibrated", {})]
SETTINGS += [(f"friction {s:.1f} / {s - 0.1:.1f}", {"ground.mu_static": round(s, 1), "ground.mu_sliding": round(s - 0.1, 1)})
             for s in (0.8, 0.7, 0.6, 0.5, 0.4, 0.3)]
SETTINGS += [(f"proprioceptive {d} ms", {"delays.proprioceptive_ms": float(d)}) for d in (1, 2, 3, 5)]
SETTINGS += [(f"motor {d} ms", {"delays.motor_ms": float(d)}) for d in (1, 2, 3, 5)]
SETTINGS += [(f"contact {d} ms", {"delays.contact_ms": float(d)}) for d in (40, 60)]
SETTINGS += [("activation 20 / 80 ms", {"activation.tau_rise_ms": 20.0, "activation.tau_fall_ms": 80.0})]

DELAYS = [("no delay", {}), ("proprioceptive 5 ms", {"delays.proprioceptive_ms": 5.0}),
          ("proprioceptive 10 ms", {"delays.proprioceptive_ms": 10.0}),
          ("proprioceptive 20 ms", {"delays.proprioceptive_ms": 20.0}), ("motor 10 ms", {"delays.motor_ms": 10.0}),
          ("proprioceptive 20 ms, motor 10 ms", {"delays.proprioceptive_ms": 20.0, "delays.motor_ms": 10.0})]
FEEDFORWARD = [(f"share {sh}, {name}", {"feedforward.share": sh, **ov}) for sh in (1.0, 0.7, 0.5, 0.3)
               for name, ov in DELAYS]
BEYOND = [("as calibrated", {})]
BEYOND += [(f"friction {s:.1f} / {s - 0.1:.1f}", {"ground.mu_static": round(s, 1), "ground.mu_sliding": round(s - 0.1, 1)})
           for s in (0.7, 0.5, 0.4, 0.3)]
BEYOND += [(f"proprioceptive {d} ms", {"delays.proprioceptive_ms": float(d)}) for d in (25, 30, 40)]
BEYOND += [(f"motor {d} ms", {"delays.motor_ms": float(d)}) for d in (15, 20)]
BEYOND += [(f"contact {d} ms", {"delays.contact_ms": float(d)}) for d in (40, 60)]
BEYOND += [("activation 20 / 80 ms", {"activation.tau_rise_ms": 20.0, "activation.tau_fall_ms": 80.0})]
LOOPS = [("as calibrated", {}), ("trunk term off (kp = kd = 0)", {"trunk.kp": 0.0, "trunk.kd": 0.0})]
LOOPS += [(f"{j} loop {d:g} ms", {f"delays.{j}_loop_ms": d}) for j, d in (("hip", 10.0), ("knee", 20.0), ("ankle", 40.0))]
LOOPS += [("loops 10 / 20 / 40 ms", {"delays.hip_loop_ms": 10.0, "delays.knee_loop_ms": 20.0,
                                      "delays.ankle_loop_ms": 40.0}),
          ("loops + motor 10 ms", {"delays.motor_ms": 10.0}),
          ("uniform 20 / 10 ms in place of the loops", {"delays.hip_loop_ms": 0.0, "delays.knee_loop_ms": 0.0,
                                                       "delays.ankle_loop_ms": 0.0, "delays.proprioceptive_ms": 20.0,
                                                       "delays.motor_ms": 10.0})]
LOOPS += [(f"friction {s:.1f} / {s - 0.1:.1f}", {"ground.mu_static": round(s, 1), "ground.mu_sliding": round(s - 0.1, 1)})
          for s in (0.7, 0.5, 0.4, 0.3)]
LOOPS += [("contact 40 ms", {"delays.contact_ms": 40.0}),
          ("activation 20 / 80 ms", {"activation.tau_rise_ms": 20.0, "activation.tau_fall_ms": 80.0})]
GRIDS = {"limits": SETTINGS, "feedforward": FEEDFORWARD, "beyond": BEYOND, "loops": LOOPS}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/human_nodelay.toml")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--settle", type=float, default=10.0)
    ap.add_argument("--out", required=True, help="output stem: writes STEM.json and STEM.csv")
    ap.add_argument("--grid", choices=sorted(GRIDS), default="limits", help="which settings (module docstring)")
    a = ap.parse_args()
    settings = GRIDS[a.grid]
    import jax

    jax.config.update("jax_enable_x64", True)
    from mjx_walker.config import walker_config as wc
    from mjx_walker.experiments.calibrate import check_modes

    base = wc.load_dict(a.config)
    buffer = {"delays.buffer_ms": 80.0}  # one compiled history for every setting of the batch
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for i, (_, ov) in enumerate(settings):
            d = copy.deepcopy(base)
            for k, v in {**ov, **buffer}.items():
                wc.set_dotted(d, k, v)
            wc.config_from_dict(d)  # a bad setting fails here, before anything runs
            paths.append(Path(tmp) / f"setting{i:02d}.toml")
            paths[-1].write_text(wc.dumps_toml(d))
        res = check_modes([str(p) for p in paths], a.seconds, a.settle)
    rows = []
    for (name, ov), r in zip(settings, res):
        gx = r["grf_x_bars"]
        row = {"setting": name, "overrides": ov, "accepted": bool(r["accepted"]),
               "walked_s": r["survived_s"], "grf_x_bars_ok": bool(r["grf_x_bars_ok"]),
               "grf_x": {m: {k: v[0] for k, v in b.items()} for m, b in gx.items()} if gx else {},
               "failed_bars": {m: [k for k, (v, ok) in b.items() if not ok] for m, b in r["bars"].items()}}
        rows.append(row)
        print(json.dumps({k: row[k] for k in ("setting", "accepted", "walked_s", "failed_bars")}))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"config": a.config, "seconds": a.seconds, "settle_s": a.settle, "device": res[0]["device"],
           "dtype": res[0]["dtype"], "base_ground": base.get("ground", {}), "rows": rows}
    out.with_suffix(".json").write_text(json.dumps(doc, indent=1))
    with open(out.with_suffix(".csv"), "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["setting", "accepted", "walked_none_s", "walked_contact_s", "walked_off_s", "walked_both_s",
                     "failed_bars", "grf_x_bars_ok"])
        for row in rows:
            ws = row["walked_s"]
            wr.writerow([row["setting"], int(row["accepted"]), *(f"{ws[m]:.1f}" for m in ("none", "contact", "off", "both")),
                         "; ".join(f"{m}: {', '.join(v)}" for m, v in row["failed_bars"].items() if v),
                         int(row["grf_x_bars_ok"])])
    print(f"wrote {out.with_suffix('.json')} and {out.with_suffix('.csv')}")


if __name__ == "__main__":
    main()
