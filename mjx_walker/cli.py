"""Command line: ``mjx-walker sweep | merge | plot | walk | response | calibrate | modes | ablate | bench``.

Every option is checked by the same validation layer as the files (:mod:`mjx_walker.schema`) before
anything is simulated. Exit codes: 0 done; 2 bad input (the message names the field and its
allowed range); 130 interrupted (progress saved where the command supports ``--resume``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

from mjx_walker.config import schema
from mjx_walker.config.walker_config import RESET_MODES, ConfigError


def _num(lo, hi, unit, option, lo_open=False):
    return schema.arg_type({"kind": "number", "lo": lo, "hi": hi, "unit": unit, "lo_open": lo_open}, option)


def _int(lo, hi, option):
    return schema.arg_type({"kind": "integer", "lo": lo, "hi": hi, "unit": ""}, option)


def _precision(name: str) -> None:
    import jax

    if name == "auto":
        name = "float32" if jax.default_backend() != "cpu" else "float64"
    jax.config.update("jax_enable_x64", name == "float64")


def _overrides(items: list[str]) -> dict:
    from mjx_walker.config.walker_config import parse_override

    return dict(parse_override(t) for t in items)


def _shard(text_value: str) -> tuple[int, int]:
    """``--shard K/N``: shard K (0-based) of N."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text_value)
    if not m:
        raise argparse.ArgumentTypeError(f"--shard = {text_value!r}: must be K/N, e.g. 0/4 (shard K of N, K in "
                                         "[0, N - 1])")
    k, n = int(m.group(1)), int(m.group(2))
    if n < 1 or k >= n:
        raise argparse.ArgumentTypeError(f"--shard = {text_value!r}: N must be at least 1 and K in [0, N - 1]"
                                         + (f" = [0, {n - 1}]" if n >= 1 else ""))
    return k, n


def _add_precision(p) -> None:
    p.add_argument("--precision", default="auto", choices=("auto", "float32", "float64"),
                   help="auto: float64 on CPU, float32 on GPU")


def _add_sweep(sub) -> None:
    s = sub.add_parser("sweep", help="push-robustness sweep (paper Fig. 5): one batched rollout, resumable")
    s.add_argument("sweep", help="sweep TOML (e.g. sweeps/fig5.toml), or a shipped sweep's name (fig5, smoke)")
    s.add_argument("--out", required=True, help="run directory (results.nc, boundaries.csv, fig5.png, ...)")
    s.add_argument("--resume", action="store_true", help="continue an interrupted run (a finished one is not rerun)")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a sweep key (horizon_s=5, steady.settle_s=2) or a walker key for every case "
                        "(controller.kappa=200); repeatable")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_precision(s)
    s.add_argument("--shard", type=_shard, default=None, metavar="K/N",
                   help="run only shard K of N (every N-th case; a job array's task K) into OUT/shard-K-of-N; "
                        "`mjx-walker merge OUT` joins the N shards")
    s.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="one job over several processes (jax.distributed): process 0's address; process K runs "
                        "shard K of --num-processes, process 0 merges them into OUT (a folder every host sees)")
    s.add_argument("--num-processes", type=schema.arg_type({"kind": "integer", "lo": 1, "hi": 100000},
                                                            "--num-processes"), default=None, metavar="N",
                   help="with --coordinator: the job's process count (one per host)")
    s.add_argument("--process-id", type=schema.arg_type({"kind": "integer", "lo": 0, "hi": 99999}, "--process-id"),
                   default=None, metavar="K", help="with --coordinator: this process, in [0, N - 1] (0: the coordinator)")


def _add_results_commands(sub) -> None:
    pl = sub.add_parser("plot", help="redraw a run's figures from its results files (never simulates)")
    pl.add_argument("dir", help="a sweep or response run directory")
    me = sub.add_parser("merge", help="join the shards `sweep --shard K/N --out DIR` wrote into DIR/results.nc "
                                      "(the results of one run; never simulates)")
    me.add_argument("dir", help="the --out folder of the shards (it holds shard-K-of-N/ for K = 0 .. N-1)")
    co = sub.add_parser("compare", help="how two sweeps of the same grid differ (precision, early acceptance, GPUs)")
    co.add_argument("a", help="run directory (the reference)")
    co.add_argument("b", help="run directory")
    co.add_argument("--out", default=None, help="write the comparison as JSON here")
    fi = sub.add_parser("findings", help="the paper's three Fig. 5 findings per walker, from a sweep's results.nc")
    fi.add_argument("dir", help="a finished sweep run directory (all four reset modes)")


def _add_walk_and_response(sub) -> None:
    w = sub.add_parser("walk", help="run one walker and write metrics, trajectory, steady state and figures")
    w.add_argument("--config", default=None, help="walker TOML (default: the shipped configs/default.toml)")
    w.add_argument("--reset", default="none", choices=RESET_MODES, help="phase-reset mode (eqs. 6-7)")
    w.add_argument("--seconds", type=_num(0, 3600, "s", "--seconds", lo_open=True), default=10.0,
                   help="simulated seconds, counted after settling for a reset mode (0, 3600]")
    w.add_argument("--fixed-trunk", action="store_true", help="HAT held in place, feet in the air")
    w.add_argument("--out", default=None, help="output directory (default runs/walk-<reset>-<time>)")
    w.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set controller.sigma=6 (repeatable)")
    _add_precision(w)
    w.add_argument("--no-figures", action="store_true", help="skip fig3/fig4")
    w.add_argument("--quiet", action="store_true", help="no progress bar")

    ff = sub.add_parser("feedforward", help="fit a walker's own eq. (5) excitation as a feedforward pattern of its "
                        "phase, from a walk run; writes the walker TOML with [feedforward]")
    ff.add_argument("run", help="a `mjx-walker walk --out DIR` run directory (walked without proprioceptive or "
                    "motor delay)")
    ff.add_argument("--harmonics", type=_int(1, 30, "--harmonics"), default=12, help="Fourier harmonics [1, 30]")
    ff.add_argument("--share", type=_num(0, 1, "", "--share"), default=1.0,
                    help="feedback's share of the command written to the config [0, 1] (1: eq. 5 alone)")
    ff.add_argument("--window", type=_num(0, 3600, "s", "--window", lo_open=True), default=10.0,
                    help="fit the last this many recorded seconds (0, 3600]")
    ff.add_argument("--out", required=True, help="walker TOML to write")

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
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a walker key (controller.kappa=200) or a steady-state key of a sweep's [steady] table "
                        "(steady.delays_at_switch=false, steady.tolerance_pct=5); repeatable")
    r.add_argument("--quiet", action="store_true")
    _add_precision(r)


def _add_calibration(sub) -> None:
    seconds = _num(0, 3600, "s", "--seconds", lo_open=True)
    settle = _num(0, 600, "s", "--settle")
    c = sub.add_parser("calibrate", help="CMA-ES search of the parameters the paper does not fix")
    c.add_argument("calib", nargs="+", help="calibration TOML (e.g. configs/calibrate.toml); several share one batch, "
                                            "each in out/<its file stem>/")
    c.add_argument("--out", required=True, help="output directory (state, history, best config)")
    c.add_argument("--resume", action="store_true", help="continue from the state file(s) in --out")
    c.add_argument("--seeds", default=None, help="several searches in one batch, e.g. 1-8 (each in out/seed-K)")
    c.add_argument("--bases", nargs="+", default=None, metavar="CONFIG",
                   help="search the one spec from each of these walkers (names or paths) in place of its "
                        "base_config, in one batch (each in out/<config stem>/)")
    _add_precision(c)

    k = sub.add_parser("modes", help="all four reset modes of one or more configs in one batched rollout")
    k.add_argument("configs", nargs="+", help="walker TOML files")
    k.add_argument("--seconds", type=seconds, default=60.0, help="counted after settling")
    k.add_argument("--settle", type=settle, default=10.0, help="seconds without reset before the switch [0, 600]")
    k.add_argument("--out", default=None, help="write the results as JSON here")
    k.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="walker config override for every config (e.g. ground.mu=0.8)")
    k.add_argument("--grf-x-bars", action="store_true",
                   help="count the horizontal-GRF bars (Winter's braking and propulsion) toward 'accepted'; "
                        "without it they are reported beside it")
    _add_precision(k)

    b = sub.add_parser("ablate", help="revert each calibrated value to the base config's and measure time to fall")
    b.add_argument("base", help="base walker TOML (e.g. configs/substitute_gains.toml)")
    b.add_argument("calibrated", help="calibrated walker TOML (e.g. configs/default.toml)")
    b.add_argument("--seconds", type=seconds, default=30.0, help="counted after settling")
    b.add_argument("--settle", type=settle, default=10.0, help="seconds without reset before the switch [0, 600]")
    b.add_argument("--out", default=None, help="write the results as JSON here")
    _add_precision(b)


def _add_bench(sub) -> None:
    be = sub.add_parser("bench", help="throughput benchmark: MJX (this device), MuJoCo C processes; writes JSON")
    be.add_argument("--batches", type=schema.arg_type({"kind": "integer", "lo": 1, "hi": 10_000_000}, "--batches"),
                    nargs="*", default=None, help="batch sizes of the raw-throughput rows (none given: no raw row; "
                    "default: 1 to 65,536 on a GPU, 1 / 16 / 64 on a CPU)")
    be.add_argument("--seconds", type=_num(0, 60, "s", "--seconds", lo_open=True), default=1.0,
                    help="simulated seconds per case in the raw rows")
    be.add_argument("--sweep", default=None, help="also time this sweep end to end (e.g. fig5)")
    be.add_argument("--sweep-out", default=None, help="keep that sweep's run directory here (default: a temp dir)")
    be.add_argument("--mujoco-c", type=schema.arg_type({"kind": "integer", "lo": 0, "hi": 4096}, "--mujoco-c"),
                    default=None, help="MuJoCo C processes, the controller compiled with numba (default: all "
                    "cores; 0: skip)")
    be.add_argument("--mujoco-c-numpy", action="store_true",
                    help="also the MuJoCo C rows with the controller in numpy (Python per step)")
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
    be.add_argument("--calibrate", default=None, metavar="SPEC",
                    help="also time generations of this calibration search at its last horizon (e.g. "
                    "configs/calibrate.toml), with the --set overrides")
    be.add_argument("--generations", type=schema.arg_type({"kind": "integer", "lo": 2, "hi": 1000}, "--generations"),
                    default=3, help="generations of the --calibrate row (the first includes the compile)")
    be.add_argument("--calibrate-horizons", type=_num(0, 600, "s", "--calibrate-horizons", lo_open=True), nargs="+",
                    default=None, metavar="S", help="one --calibrate row for each of these horizons, s (default: the "
                    "spec's last, its longest generation)")
    be.add_argument("--out", default=None, help="results JSON (default benchmarks/results/<date>-<device>.json)")
    be.add_argument("--quiet", action="store_true")
    _add_precision(be)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mjx-walker", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    _add_sweep(sub)
    _add_results_commands(sub)
    _add_walk_and_response(sub)
    _add_calibration(sub)
    _add_bench(sub)
    return ap


def _check_multihost(args) -> None:
    """The multi-process options agree (checked before JAX starts, so before anything is simulated)."""
    if args.command != "sweep":
        return
    if args.coordinator is None:
        if args.num_processes is not None or args.process_id is not None:
            raise ConfigError("--num-processes / --process-id: only with --coordinator HOST:PORT (independent shards "
                              "without a coordinator: --shard K/N)")
        return
    if args.shard is not None:
        raise ConfigError("--shard with --coordinator: a distributed job shards the sweep itself (process K runs "
                          "shard K of --num-processes); give one or the other")
    if args.num_processes is None or args.process_id is None:
        raise ConfigError("--coordinator: give --num-processes N and --process-id K too")
    if args.process_id >= args.num_processes:
        raise ConfigError(f"--process-id = {args.process_id}: must be in [0, {args.num_processes - 1}] "
                          f"(--num-processes = {args.num_processes})")
    if not re.fullmatch(r"\[?[\w.:-]+\]?:\d{1,5}", args.coordinator):
        raise ConfigError(f"--coordinator = {args.coordinator!r}: must be HOST:PORT, e.g. 10.0.0.1:1234")


def _distributed(args) -> None:
    """A multi-process sweep (``--coordinator``): join the job before JAX starts its backends. Every
    process then works on its own local devices only: the default device is its first one (JAX's
    default, the job's first device, belongs to process 0: a ``device_put`` in another process fails)."""
    if getattr(args, "coordinator", None):
        import jax

        jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id)
        jax.config.update("jax_default_device", jax.local_devices()[0])


def _cpu_devices(start=None) -> None:
    """Let a CPU-only run use every core: one XLA host device per core (the engine shards the case axis
    over all local devices), unless ``XLA_FLAGS`` already chooses, or ``MJX_WALKER_CPU_DEVICES`` says how
    many (1: off). Must run before JAX starts its backends; on a GPU the extra host devices stay unused.
    ``start``: called just before the backends start (``jax.distributed.initialize`` must come first)."""
    start = start or (lambda: None)
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:
        start()
        return
    n = os.environ.get("MJX_WALKER_CPU_DEVICES", "") or str(len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                                                            else os.cpu_count() or 1)
    if not n.isdigit() or int(n) < 1:
        raise ConfigError(f"MJX_WALKER_CPU_DEVICES = {n!r}: must be a positive integer")
    if int(n) == 1:
        start()
        return
    os.environ["XLA_FLAGS"] = (flags + f" --xla_force_host_platform_device_count={int(n)}").strip()
    import jax

    try:
        start()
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


def _compare(args) -> int:
    from mjx_walker.io import results

    c = results.compare(results.open_results(args.a), results.open_results(args.b))
    if args.out:
        from mjx_walker.config.outputs import check_file_target

        check_file_target(args.out).write_text(json.dumps(c, indent=2, default=float) + "\n")
    print(json.dumps({k: v for k, v in c.items() if k != "moved"}))
    return 0


def _findings(args) -> int:
    from mjx_walker.io import findings

    try:
        rows = findings.write(args.dir)
    except ValueError as exc:
        raise ConfigError(f"findings {args.dir}: {exc}") from None
    print(findings.markdown(rows))
    return 0


def _walk(args) -> int:
    from mjx_walker.config.walker_config import load_config
    from mjx_walker.experiments.walk import walk

    cfg = load_config(args.config, _overrides(args.set))
    out = args.out or os.path.join("runs", f"walk-{args.reset}-{time.strftime('%Y%m%d-%H%M%S')}")
    m = walk(cfg, reset=args.reset, seconds=args.seconds, fixed_trunk=args.fixed_trunk, out_dir=out,
             progress_bar=not args.quiet, figures=not args.no_figures)
    print(json.dumps({k: m[k] for k in ("outcome", "seconds", "cycle_s", "duty_factor", "speed_m_s",
                                         "rms_deg") if k in m}))
    print(f"wrote {Path(out).resolve()}")
    return 0


def _response(args) -> int:
    from mjx_walker.engine.steady import SteadySpec
    from mjx_walker.experiments import response

    out = args.out or os.path.join("runs", f"response-{time.strftime('%Y%m%d-%H%M%S')}")
    overrides = _overrides(args.set)
    steady = {k.removeprefix("steady."): overrides.pop(k) for k in list(overrides) if k.startswith("steady.")}
    spec = schema.build(SteadySpec, steady, "steady") if steady else None
    res = response.run(args.config, out, reset=args.reset, magnitude=args.magnitude, timing=args.timing,
                       duration=args.duration, seconds=args.seconds, overrides=overrides,
                       progress_bar=not args.quiet, steady_spec=spec)
    for r in res["cases"]:
        print(json.dumps({k: r[k] for k in ("magnitude_N", "timing_pct", "outcome", "contact_shift_s")}))
    print(f"wrote {Path(out).resolve()}")
    return 0


def _modes(args) -> int:
    from mjx_walker.experiments.calibrate import check_modes

    res = check_modes(args.configs, args.seconds, args.settle, args.out, overrides=_overrides(args.set),
                      count_grf_x_bars=args.grf_x_bars)
    for r in res:
        print(r["config"], "ACCEPTED" if r["accepted"] else "not accepted",
              "horizontal-GRF bars " + ("met" if r.get("grf_x_bars_ok") else "not met"),
              {m: round(v, 3) for m, v in r["survived_s"].items()},
              {m: {k: (mm or {}).get(k) for k in ("cycle_s", "duty_factor", "cycle_change_pct")}
               for m, mm in r["metrics_by_mode"].items()})
    return 0


def _ablate(args) -> int:
    from mjx_walker.experiments.calibrate import ablation

    for r in ablation(args.base, args.calibrated, args.seconds, args.settle, args.out):
        print(f"{r['reverted'][:70]:70s}", {m: round(v, 2) for m, v in r["walked_s"].items()})
    return 0


def _calibrate(args) -> int:
    from mjx_walker.experiments.calibrate import calibrate, parse_seeds

    seeds = parse_seeds(args.seeds, 0) if args.seeds is not None else None
    calibrate(args.calib[0] if len(args.calib) == 1 else args.calib, args.out, resume=args.resume, seeds=seeds,
              bases=args.bases)
    return 0


def _bench(args) -> int:
    from mjx_walker.experiments import bench

    bench.main(args)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    args.writer = _early_writer(args)
    try:
        _check_multihost(args)
        _cpu_devices(start=lambda: _distributed(args))
        _compile_cache()
        _precision(getattr(args, "precision", "auto"))
        return COMMANDS[args.command](args)
    except ConfigError as exc:
        print(f"mjx-walker: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        msg = str(exc) or "interrupted"
        print(f"\nmjx-walker: {msg}", file=sys.stderr)
        return 130
    except _shard_failed() as exc:
        print(f"mjx-walker: error: {exc}", file=sys.stderr)
        return 1
    finally:
        if getattr(args, "writer", None) is not None:  # not handed to a sweep (it failed before it started)
            args.writer.close()


def _early_writer(args):
    """A sweep's writer process (``io.writer``), started before anything else where the sweep will probably
    run on a GPU: its imports (xarray, matplotlib) then run beside this process's own and the device's
    start-up. ``sweep.run`` closes it, used or not (on a CPU, or ``engine.writer = "inline"``)."""
    if args.command != "sweep" or getattr(args, "coordinator", None):
        return None
    from mjx_walker.io import writer

    return writer.started_if_gpu()


def _shard_failed():
    """The failure of another process of a distributed sweep (imported only once one was run)."""
    mod = sys.modules.get("mjx_walker.experiments.shards")
    return mod.ShardFailed if mod is not None else ()


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _summary(a: dict, out) -> None:
    """A finished run's one-line summary, from its results' attributes."""
    total = {"total_s": round(float(a["total_s"]), 2)} if "total_s" in a else {}  # (files written too)
    print(json.dumps({"cases": int(a["cases"]), "wall_s": round(float(a["wall_s"]), 2), **total,
                      "run_s": round(float(a["run_s"]), 2), "compile_s": round(float(a["compile_s"]), 2),
                      "device": a["device"], "dtype": a["dtype"]}))
    print(f"wrote {Path(out).resolve()}")


def _sweep(args) -> int:
    from mjx_walker.experiments import sweep

    sw = sweep.load(args.sweep, args.set)
    if args.coordinator:
        from mjx_walker.experiments import shards

        attrs = dict(shards.run_distributed(sw, args.out, args.process_id, args.num_processes, resume=args.resume,
                                            progress_bar=not args.quiet, log=_log).attrs)
    else:  # (the files written, not read back: the summary is the results' attributes)
        early, args.writer = args.writer, None
        attrs = sweep.run(sw, args.out, resume=args.resume, progress_bar=not args.quiet, log=_log, shard=args.shard,
                          dataset=False, writer=early)
    _summary(attrs, sweep.shard_folder(args.out, args.shard) if args.shard else args.out)
    return 0


def _merge(args) -> int:
    from mjx_walker.experiments import shards

    _summary(shards.merge(args.dir, log=_log).attrs, args.dir)
    return 0


def _feedforward(args) -> int:
    from mjx_walker.experiments import feedforward

    report = feedforward.write(args.run, args.out, args.harmonics, args.share, args.window)
    print(json.dumps(report))
    print(f"wrote {Path(args.out).resolve()}")
    return 0


def _plot(args) -> int:
    from mjx_walker.io import plots, results

    d = Path(args.dir)
    done = []
    if (d / "results.nc").is_file():
        plots.write_derived(results.open_results(d), d)
        done += ["boundaries.csv", "fig5.png"]
    if (d / "response.json").is_file():
        from mjx_walker.experiments import response

        response.redraw(d)
        done.append("fig6.png")
    if not done:
        raise ConfigError(f"plot {d}: no results.nc or response.json there (nothing to draw)")
    print(f"redrew {', '.join(done)} in {d.resolve()}")
    return 0


COMMANDS = {"sweep": _sweep, "merge": _merge, "plot": _plot, "compare": _compare, "findings": _findings,
            "walk": _walk, "feedforward": _feedforward, "response": _response, "modes": _modes, "ablate": _ablate, "calibrate": _calibrate,
            "bench": _bench}


if __name__ == "__main__":
    sys.exit(main())
