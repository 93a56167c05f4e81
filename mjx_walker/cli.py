"""Command line: ``mjx-walker walk`` and ``mjx-walker calibrate``.

Bad arguments or configs exit with code 2 and a message naming the field and its allowed range.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from .config import RESET_MODES, ConfigError


def _precision(name: str) -> None:
    import jax

    if name == "auto":
        name = "float32" if jax.default_backend() != "cpu" else "float64"
    jax.config.update("jax_enable_x64", name == "float64")


def _overrides(items: list[str]) -> dict:
    from .config import parse_override

    return dict(parse_override(t) for t in items)


def _positive_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seconds {text!r}: must be a number of seconds in (0, 3600]")
    if not (0 < v <= 3600):
        raise argparse.ArgumentTypeError(f"--seconds {v}: allowed range is (0, 3600] s")
    return v


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mjx-walker", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    w = sub.add_parser("walk", help="run one walker and write metrics, trajectory, steady state and figures")
    w.add_argument("--config", default=None, help="walker TOML (default: configs/default.toml)")
    w.add_argument("--reset", default="none", choices=RESET_MODES, help="phase-reset mode (eqs. 6-7)")
    w.add_argument("--seconds", type=_positive_seconds, default=10.0,
                   help="simulated seconds, counted after settling for a reset mode (0, 3600]")
    w.add_argument("--fixed-trunk", action="store_true", help="HAT held in place, feet in the air")
    w.add_argument("--out", default=None, help="output directory (default runs/walk-<reset>-<time>)")
    w.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set controller.sigma=6 (repeatable)")
    w.add_argument("--precision", default="auto", choices=("auto", "float32", "float64"),
                   help="auto: float64 on CPU, float32 on GPU")
    w.add_argument("--no-figures", action="store_true", help="skip fig3/fig4")
    w.add_argument("--quiet", action="store_true", help="no progress lines")
    c = sub.add_parser("calibrate", help="CMA-ES search of the parameters the paper does not fix")
    c.add_argument("calib", help="calibration TOML (e.g. configs/calibrate.toml)")
    c.add_argument("--out", required=True, help="output directory (state, history, best config)")
    c.add_argument("--resume", action="store_true", help="continue from the state file in --out")
    c.add_argument("--precision", default="auto", choices=("auto", "float32", "float64"))
    k = sub.add_parser("modes", help="all four reset modes of one or more configs in one batched rollout")
    k.add_argument("configs", nargs="+", help="walker TOML files")
    k.add_argument("--seconds", type=_positive_seconds, default=60.0, help="counted after settling")
    k.add_argument("--settle", type=float, default=10.0, help="seconds without reset before the switch")
    k.add_argument("--out", default=None, help="write the results as JSON here")
    k.add_argument("--precision", default="auto", choices=("auto", "float32", "float64"))
    b = sub.add_parser("ablate", help="revert each calibrated value to the base config's and measure time to fall")
    b.add_argument("base", help="base walker TOML (e.g. configs/substitute_gains.toml)")
    b.add_argument("calibrated", help="calibrated walker TOML (e.g. configs/default.toml)")
    b.add_argument("--seconds", type=_positive_seconds, default=30.0, help="counted after settling")
    b.add_argument("--settle", type=float, default=10.0, help="seconds without reset before the switch")
    b.add_argument("--out", default=None, help="write the results as JSON here")
    b.add_argument("--precision", default="auto", choices=("auto", "float32", "float64"))
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        _precision(args.precision)
        if args.command == "walk":
            from .config import load_config
            from .walk import walk

            cfg = load_config(args.config, _overrides(args.set))
            out = args.out or os.path.join("runs", f"walk-{args.reset}-{time.strftime('%Y%m%d-%H%M%S')}")
            m = walk(cfg, reset=args.reset, seconds=args.seconds, fixed_trunk=args.fixed_trunk, out_dir=out,
                     progress=not args.quiet, figures=not args.no_figures)
            print(json.dumps({k: m[k] for k in ("outcome", "seconds", "cycle_s", "duty_factor", "speed_m_s",
                                                 "rms_deg") if k in m}))
            print(f"wrote {Path(out).resolve()}")
            return 0
        if args.command == "modes":
            from .calibrate import check_modes

            res = check_modes(args.configs, args.seconds, args.settle, args.out)
            for r in res:
                print(r["config"], {m: round(v, 3) for m, v in r["survived_s"].items()},
                      {m: {k: (mm or {}).get(k) for k in ("cycle_s", "duty_factor", "cycle_change_pct")}
                       for m, mm in r["metrics_by_mode"].items()})
            return 0
        if args.command == "ablate":
            from .calibrate import ablation

            for r in ablation(args.base, args.calibrated, args.seconds, args.settle, args.out):
                print(f"{r['reverted'][:70]:70s}", {m: round(v, 2) for m, v in r["walked_s"].items()})
            return 0
        if args.command == "calibrate":
            from .calibrate import calibrate

            calibrate(args.calib, args.out, resume=args.resume)
            return 0
    except ConfigError as exc:
        print(f"mjx-walker: error: {exc}", file=sys.stderr)
        return 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
