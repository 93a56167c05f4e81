"""Command line: ``mjx-walker sweep | plot | walk | response | calibrate | modes | ablate | bench``.

Every option is checked by the same validation layer as the files (:mod:`mjx_walker.schema`) before
anything is simulated. Exit codes: 0 done; 2 bad input (the message names the field and its
allowed range); 130 interrupted (progress saved where the command supports ``--resume``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from . import schema
from .config import RESET_MODES, ConfigError


def _num(lo, hi, unit, option, lo_open=False):
    return schema.arg_type({"kind": "number", "lo": lo, "hi": hi, "unit": unit, "lo_open": lo_open}, option)


def _precision(name: str) -> None:
    import jax

    if name == "auto":
        name = "float32" if jax.default_backend() != "cpu" else "float64"
    jax.config.update("jax_enable_x64", name == "float64")


def _overrides(items: list[str]) -> dict:
    from .config import parse_override

    return dict(parse_override(t) for t in items)


def _distributed(args) -> None:
    """Multi-host runs: every host runs the same command with its own --process-id (README)."""
    if getattr(args, "coordinator", None):
        import jax

        jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id)


def _add_precision(p) -> None:
    p.add_argument("--precision", default="auto", choices=("auto", "float32", "float64"),
                   help="auto: float64 on CPU, float32 on GPU")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mjx-walker", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    seconds = _num(0, 3600, "s", "--seconds", lo_open=True)
    settle = _num(0, 600, "s", "--settle")

    s = sub.add_parser("sweep", help="push-robustness sweep (paper Fig. 5): one batched rollout, resumable")
    s.add_argument("sweep", help="sweep TOML (e.g. sweeps/fig5.toml), or a shipped sweep's name (fig5, smoke)")
    s.add_argument("--out", required=True, help="run directory (results.nc, boundaries.csv, fig5.png, ...)")
    s.add_argument("--resume", action="store_true", help="continue an interrupted run (a finished one is not rerun)")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a sweep key (horizon_s=5, steady.settle_s=2) or a walker key for every case "
                        "(controller.kappa=200); repeatable")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_precision(s)
    s.add_argument("--coordinator", default=None, help="multi-host: coordinator address host:port")
    s.add_argument("--num-processes", type=schema.arg_type({"kind": "integer", "lo": 1, "hi": 100000},
                                                            "--num-processes"), default=1)
    s.add_argument("--process-id", type=schema.arg_type({"kind": "integer", "lo": 0, "hi": 99999}, "--process-id"),
                   default=0)

    pl = sub.add_parser("plot", help="redraw a run's figures from its results files (never simulates)")
    pl.add_argument("dir", help="a sweep or response run directory")
    co = sub.add_parser("compare", help="how two sweeps of the same grid differ (precision, early acceptance, GPUs)")
    co.add_argument("a", help="run directory (the reference)")
    co.add_argument("b", help="run directory")
    co.add_argument("--out", default=None, help="write the comparison as JSON here")
    fi = sub.add_parser("findings", help="the paper's three Fig. 5 findings per walker, from a sweep's results.nc")
    fi.add_argument("dir", help="a finished sweep run directory (all four reset modes)")

    w = sub.add_parser("walk", help="run one walker and write metrics, trajectory, steady state and figures")
    w.add_argument("--config", default=None, help="walker TOML (default: the shipped configs/default.toml)")
    w.add_argument("--reset", default="none", choices=RESET_MODES, help="phase-reset mode (eqs. 6-7)")
    w.add_argument("--seconds", type=seconds, default=10.0,
                   help="simulated seconds, counted after settling for a reset mode (0, 3600]")
    w.add_argument("--fixed-trunk", action="store_true", help="HAT held in place, feet in the air")
    w.add_argument("--out", default=None, help="output directory (default runs/walk-<reset>-<time>)")
    w.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set controller.sigma=6 (repeatable)")
    _add_precision(w)
    w.add_argument("--no-figures", action="store_true", help="skip fig3/fig4")
    w.add_argument("--quiet", action="store_true", help="no progress bar")

    r = sub.add_parser("response", help="one pushed case beside the unpushed one (paper Fig. 6)")
    r.add_argument("--config", default=None, help="walker TOML or shipped name (default: default)")
    r.add_argument("--reset", default="both", choices=RESET_MODES)
    r.add_argument("--magnitude", type=_num(-10000, 10000, "N", "--magnitude"), default=None,
                   help="push force (N, + forward); none: the paper's two examples, -140 N and +60 N at 30 %%")
    r.add_argument("--timing", type=_num(0, 100, "%", "--timing"), default=None,
                   help="onset, %% of the cycle after a right heel contact")
    r.add_argument("--duration", type=_num(0, 10, "s", "--duration", lo_open=True), default=0.1)
    r.add_argument("--seconds", type=_num(0, 600, "s", "--seconds", lo_open=True), default=10.0,
                   help="walked after the push onset")
    r.add_argument("--out", default=None, help="output directory (default runs/response-<time>)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    r.add_argument("--quiet", action="store_true")
    _add_precision(r)

    c = sub.add_parser("calibrate", help="CMA-ES search of the parameters the paper does not fix")
    c.add_argument("calib", help="calibration TOML (e.g. configs/calibrate.toml)")
    c.add_argument("--out", required=True, help="output directory (state, history, best config)")
    c.add_argument("--resume", action="store_true", help="continue from the state file(s) in --out")
    c.add_argument("--seeds", default=None, help="several searches in one batch, e.g. 1-8 (each in out/seed-K)")
    _add_precision(c)

    k = sub.add_parser("modes", help="all four reset modes of one or more configs in one batched rollout")
    k.add_argument("configs", nargs="+", help="walker TOML files")
    k.add_argument("--seconds", type=seconds, default=60.0, help="counted after settling")
    k.add_argument("--settle", type=settle, default=10.0, help="seconds without reset before the switch [0, 600]")
    k.add_argument("--out", default=None, help="write the results as JSON here")
    k.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="walker config override for every config (e.g. ground.mu=0.8)")
    _add_precision(k)

    b = sub.add_parser("ablate", help="revert each calibrated value to the base config's and measure time to fall")
    b.add_argument("base", help="base walker TOML (e.g. configs/substitute_gains.toml)")
    b.add_argument("calibrated", help="calibrated walker TOML (e.g. configs/default.toml)")
    b.add_argument("--seconds", type=seconds, default=30.0, help="counted after settling")
    b.add_argument("--settle", type=settle, default=10.0, help="seconds without reset before the switch [0, 600]")
    b.add_argument("--out", default=None, help="write the results as JSON here")
    _add_precision(b)

    be = sub.add_parser("bench", help="throughput benchmark: MJX (this device), MuJoCo C processes; writes JSON")
    be.add_argument("--batches", type=schema.arg_type({"kind": "integer", "lo": 1, "hi": 10_000_000}, "--batches"),
                    nargs="+", default=None, help="batch sizes of the raw-throughput rows")
    be.add_argument("--seconds", type=_num(0, 60, "s", "--seconds", lo_open=True), default=1.0,
                    help="simulated seconds per case in the raw rows")
    be.add_argument("--sweep", default=None, help="also time this sweep end to end (e.g. fig5)")
    be.add_argument("--sweep-out", default=None, help="keep that sweep's run directory here (default: a temp dir)")
    be.add_argument("--mujoco-c", type=schema.arg_type({"kind": "integer", "lo": 0, "hi": 4096}, "--mujoco-c"),
                    default=None, help="MuJoCo C processes (default: all cores; 0: skip)")
    be.add_argument("--unroll", type=schema.arg_type({"kind": "integer", "lo": 1, "hi": 64}, "--unroll"), default=1,
                    help="steps per device-loop iteration in the raw rows")
    be.add_argument("--cpu-devices", type=schema.arg_type({"kind": "integer", "lo": 1, "hi": 4096}, "--cpu-devices"),
                    nargs="*", default=None, help="MJX-on-CPU rows over this many forced host devices (e.g. 1 4 16)")
    be.add_argument("--cpu-batch", type=schema.arg_type({"kind": "integer", "lo": 1, "hi": 1_000_000}, "--cpu-batch"),
                    default=256, help="batch of the MJX-on-CPU rows")
    be.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="walker config override for the raw rows (e.g. sim.jacobian=dense)")
    be.add_argument("--sweep-set", action="append", default=[], metavar="KEY=VALUE",
                    help="--set for the --sweep row (e.g. sim.contact_damping=implicit)")
    be.add_argument("--out", default=None, help="results JSON (default benchmarks/results/<date>-<device>.json)")
    be.add_argument("--quiet", action="store_true")
    _add_precision(be)
    return ap


def _cpu_devices() -> None:
    """Let a CPU-only run use every core: one XLA host device per core (the engine shards the case axis
    over all local devices), unless ``XLA_FLAGS`` already chooses, or ``MJX_WALKER_CPU_DEVICES`` says how
    many (1: off). Must run before JAX starts its backends; on a GPU the extra host devices stay unused."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:
        return
    n = os.environ.get("MJX_WALKER_CPU_DEVICES", "") or str(len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                                                            else os.cpu_count() or 1)
    if not n.isdigit() or int(n) < 1:
        raise ConfigError(f"MJX_WALKER_CPU_DEVICES = {n!r}: must be a positive integer")
    if int(n) > 1:
        os.environ["XLA_FLAGS"] = (flags + f" --xla_force_host_platform_device_count={int(n)}").strip()
        import jax

        try:
            jax.devices()  # the backends read XLA_FLAGS now; processes started later get the user's own
        finally:
            if flags:
                os.environ["XLA_FLAGS"] = flags
            else:
                os.environ.pop("XLA_FLAGS", None)


def _compile_cache() -> None:
    """A persistent XLA compilation cache, so that a second run of the same sweep (or a resumed one) does
    not compile again: ``$MJX_WALKER_CACHE_DIR`` (``0``: off), else ``$XDG_CACHE_HOME/mjx-walker/xla`` or
    ``~/.cache/mjx-walker/xla``. JAX's own ``JAX_COMPILATION_CACHE_DIR`` takes precedence. Programs that
    took at least 0.1 s to compile are kept (JAX's default, 1 s, leaves out the initial states' program,
    compiled again in every run: about 0.45 s on a 2-core CPU), eager one-op programs are not."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    d = os.environ.get("MJX_WALKER_CACHE_DIR", "")
    if d == "0":
        return
    if not d:
        root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        d = os.path.join(root, "mjx-walker", "xla")
    try:
        os.makedirs(d, exist_ok=True)
    except OSError:
        return  # an unwritable home: run without a cache rather than fail
    import jax

    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        _cpu_devices()
        _compile_cache()
        _precision(getattr(args, "precision", "auto"))
        if args.command == "sweep":
            return _sweep(args)
        if args.command == "plot":
            return _plot(args)
        if args.command == "compare":
            from . import results

            c = results.compare(results.open_results(args.a), results.open_results(args.b))
            if args.out:
                from .outputs import check_file_target

                check_file_target(args.out).write_text(json.dumps(c, indent=2, default=float) + "\n")
            print(json.dumps({k: v for k, v in c.items() if k != "moved"}))
            return 0
        if args.command == "findings":
            from . import findings

            try:
                rows = findings.write(args.dir)
            except ValueError as exc:
                raise ConfigError(f"findings {args.dir}: {exc}") from None
            print(findings.markdown(rows))
            return 0
        if args.command == "walk":
            from .config import load_config
            from .walk import walk

            cfg = load_config(args.config, _overrides(args.set))
            out = args.out or os.path.join("runs", f"walk-{args.reset}-{time.strftime('%Y%m%d-%H%M%S')}")
            m = walk(cfg, reset=args.reset, seconds=args.seconds, fixed_trunk=args.fixed_trunk, out_dir=out,
                     progress_bar=not args.quiet, figures=not args.no_figures)
            print(json.dumps({k: m[k] for k in ("outcome", "seconds", "cycle_s", "duty_factor", "speed_m_s",
                                                 "rms_deg") if k in m}))
            print(f"wrote {Path(out).resolve()}")
            return 0
        if args.command == "response":
            from . import response

            out = args.out or os.path.join("runs", f"response-{time.strftime('%Y%m%d-%H%M%S')}")
            res = response.run(args.config, out, reset=args.reset, magnitude=args.magnitude, timing=args.timing,
                               duration=args.duration, seconds=args.seconds, overrides=_overrides(args.set),
                               progress_bar=not args.quiet)
            for r in res["cases"]:
                print(json.dumps({k: r[k] for k in ("magnitude_N", "timing_pct", "outcome", "contact_shift_s")}))
            print(f"wrote {Path(out).resolve()}")
            return 0
        if args.command == "modes":
            from .calibrate import check_modes

            res = check_modes(args.configs, args.seconds, args.settle, args.out, overrides=_overrides(args.set))
            for r in res:
                print(r["config"], "ACCEPTED" if r["accepted"] else "not accepted",
                      {m: round(v, 3) for m, v in r["survived_s"].items()},
                      {m: {k: (mm or {}).get(k) for k in ("cycle_s", "duty_factor", "cycle_change_pct")}
                       for m, mm in r["metrics_by_mode"].items()})
            return 0
        if args.command == "ablate":
            from .calibrate import ablation

            for r in ablation(args.base, args.calibrated, args.seconds, args.settle, args.out):
                print(f"{r['reverted'][:70]:70s}", {m: round(v, 2) for m, v in r["walked_s"].items()})
            return 0
        if args.command == "calibrate":
            from .calibrate import calibrate, parse_seeds

            seeds = parse_seeds(args.seeds, 0) if args.seeds is not None else None
            calibrate(args.calib, args.out, resume=args.resume, seeds=seeds)
            return 0
        if args.command == "bench":
            from . import bench

            bench.main(args)
            return 0
    except ConfigError as exc:
        print(f"mjx-walker: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        msg = str(exc) or "interrupted"
        print(f"\nmjx-walker: {msg}", file=sys.stderr)
        return 130
    return 2


def _sweep(args) -> int:
    from . import sweep

    _distributed(args)
    sw = sweep.load(args.sweep, args.set)
    log = (lambda m: print(m, file=sys.stderr, flush=True))
    ds = sweep.run(sw, args.out, resume=args.resume, progress_bar=not args.quiet, log=log)
    print(json.dumps({"cases": int(ds.attrs["cases"]), "wall_s": round(float(ds.attrs["wall_s"]), 2),
                      "run_s": round(float(ds.attrs["run_s"]), 2), "compile_s": round(float(ds.attrs["compile_s"]), 2),
                      "device": ds.attrs["device"], "dtype": ds.attrs["dtype"]}))
    print(f"wrote {Path(args.out).resolve()}")
    return 0


def _plot(args) -> int:
    from . import results

    d = Path(args.dir)
    done = []
    if (d / "results.nc").is_file():
        results.write_derived(results.open_results(d), d)
        done += ["boundaries.csv", "fig5.png"]
    if (d / "response.json").is_file():
        from . import response

        response.redraw(d)
        done.append("fig6.png")
    if not done:
        raise ConfigError(f"plot {d}: no results.nc or response.json there (nothing to draw)")
    print(f"redrew {', '.join(done)} in {d.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
