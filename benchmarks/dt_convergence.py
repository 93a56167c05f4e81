"""Time-step convergence of the default walker, explicit vs implicit ground dampers (issue 8).

For each (dt, sim.contact_damping) the default walks ``--settle`` s without reset, then each of the four
reset modes ``--seconds`` s (the ``modes`` protocol, one batched rollout per dt: dt changes the compiled
model). Prints one table (outcome, cycle, duty, speed, joint RMS and GRF peaks per mode) and writes a
JSON list of rows. The reference row is the smallest dt given.

    python benchmarks/dt_convergence.py --dt 0.25 0.5 1.0 --damping explicit implicit --out dt.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mjx_walker.config import walker_config as config_mod
from mjx_walker.analysis.gait import jsonable
from mjx_walker.experiments.calibrate import check_modes
from mjx_walker.config.walker_config import RESET_MODES


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="walker config (default: the packaged default)")
    ap.add_argument("--dt", type=float, nargs="+", default=[0.25, 0.5, 1.0], help="time steps, ms")
    ap.add_argument("--damping", nargs="+", default=["explicit", "implicit"], choices=["explicit", "implicit"])
    ap.add_argument("--settle", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--out", default=None, help="JSON results file")
    args = ap.parse_args(argv)
    path = args.config or str(config_mod.default_config_path())
    rows = []
    for damping in args.damping:
        for dt_ms in args.dt:
            t0 = time.perf_counter()
            overrides = {"sim.dt_s": dt_ms / 1000.0, "sim.contact_damping": damping}
            rec_steps = round(0.005 / (dt_ms / 1000.0))  # records every ~5 ms, a whole number of steps
            if abs(rec_steps * dt_ms / 1000.0 - 0.005) > 1e-12:
                overrides["sim.record_interval_s"] = max(rec_steps, 1) * dt_ms / 1000.0
            r = check_modes([path], args.seconds, args.settle, overrides=overrides)[0]  # the `modes` command
            for m in RESET_MODES:
                met = r["metrics_by_mode"][m] or {}
                row = {"dt_ms": dt_ms, "contact_damping": damping, "mode": m, "outcome": r["outcome"][m],
                       "walked_s": r["survived_s"][m], "wall_s": time.perf_counter() - t0,
                       "bars_met": bool(met) and all(ok for _, ok in r["bars"][m].values())}
                for k in ("cycle_s", "duty_factor", "speed_m_s", "rms_deg", "grf_peaks_bw"):
                    row[k] = met.get(k)
                rows.append(row)
                print(f"{damping:8s} dt {dt_ms:5.2f} ms {m:8s} {row['outcome']:8s} walked {row['walked_s']:5.1f} s  "
                      f"cycle {row['cycle_s'] or float('nan'):.4f}  duty {row['duty_factor'] or float('nan'):.4f}  "
                      f"speed {row['speed_m_s'] or float('nan'):.3f}  bars {'met' if row['bars_met'] else 'MISSED'}",
                      flush=True)
            if args.out:
                Path(args.out).write_text(json.dumps(jsonable(rows), indent=2) + "\n")
    return 0

if __name__ == "__main__":
    raise SystemExit(main())
