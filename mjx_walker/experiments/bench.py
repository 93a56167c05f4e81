"""``mjx-walker bench``: throughput of the batched engine beside what users would run instead.

Rows (printed as one table and written as JSON, ``benchmarks/results/<date>-<device>.json``):

- ``mjx`` (this process's default device): raw throughput, ``batch`` cases of the default walker
  walking ``--seconds`` each, no early stop; compile and run timed apart; peak device memory;
- ``mjx-sweep`` (``--sweep fig5``): a whole sweep end to end (steady states, cases, compaction):
  ``cases``, ``fig5_wall_s`` (wall time without compile), compile, peak memory, and the effective
  throughput users feel: case-seconds decided per wall second;
- ``mjx-cpu`` (``--cpu-devices 1 2 4 ...``): MJX on this host's CPU with the case axis sharded over
  that many forced host devices (one subprocess each);
- ``mujoco-c`` (``--mujoco-c N``): the same model and controller stepped by MuJoCo C with the
  controller in numpy (:mod:`mjx_walker.baseline`), one process per core, on the same host in the
  same run; with ``--sweep`` also the outcome agreement of a sample of the sweep's cases.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from mjx_walker import __version__
from mjx_walker.config import walker_config as config_mod
from mjx_walker import engine
from mjx_walker.engine import program_store
from mjx_walker.model import walker
from mjx_walker.config.walker_config import ConfigError


def _device_name() -> str:
    d = jax.devices()[0]
    return getattr(d, "device_kind", str(d)) if d.platform != "cpu" else f"cpu-{os.cpu_count()}core"


_peak_bytes = engine.peak_device_bytes


def raw_row(cfg, batch: int, seconds: float, unroll: int = 1) -> dict:
    """Raw throughput: ``batch`` walkers for ``seconds`` each (every case stepped to the end)."""
    w = walker.make_walker(cfg)
    dt = w.dt
    steps = int(round(seconds / dt))
    p1 = walker.params_from_config(cfg, xp=np)
    p = engine.batch([p1] * batch)
    p = p.replace(init_vx=p.init_vx + np.linspace(-0.05, 0.05, batch).astype(p.init_vx.dtype),
                  stop_step=np.full(batch, steps, np.int32))
    s = engine.init_batch(w, p)
    chunk = min(steps, int(round(0.5 / dt)))
    res = engine.rollout(w, p, s, steps, chunk_steps=chunk, stop_when_done=False, unroll=unroll)
    info = res.info
    n = batch * info["chunks"] * chunk
    return {"engine": "mjx", "device": _device_name(), "dtype": str(np.dtype(walker.native_dtype())),
            "batch": batch, "steps_per_s": n / info["run_s"], "sim_s_per_wall_s": n * dt / info["run_s"],
            "compile_s": info["compile_s"], "run_s": info["run_s"], "steps": n, "dt_s": dt,
            "case_s_decided_per_wall_s": n * dt / info["run_s"],  # raw: every case is stepped to the end
            "us_per_step": 1e6 * info["run_s"] / (n / batch),  # wall time of one step of the whole batch
            "peak_bytes": _peak_bytes(), "devices": len(info["devices"]), "jacobian": cfg.sim.jacobian,
            "contact_damping": cfg.sim.contact_damping, "dynamics": cfg.sim.dynamics, "backend": w.backend, "unroll": unroll, "xla_flags": os.environ.get("XLA_FLAGS", "")}


def sweep_row(name: str, sw, out_dir: Path, log=None, overrides=(), writer=None) -> dict:
    """The ``mjx-sweep`` row: the loaded sweep ``sw`` (file ``name``, ``--sweep-set`` ``overrides``) run end to end.
    ``writer``: its writer process, started with the command (as ``mjx-walker sweep`` starts it)."""
    from mjx_walker.experiments import sweep

    t0 = time.perf_counter()
    a = sweep.run(sw, out_dir, progress_bar=False, log=log, dataset=False, writer=writer)  # (files not read back)
    wall = time.perf_counter() - t0
    compile_s = float(a["compile_s"])
    steady_compile_s = float(a.get("steady_compile_s", float("nan")))  # NaN: steady states resumed from a file
    prepare_compile_s = float(a.get("prepare_compile_s", 0.0))  # the steady states' first program lowered
    row = {"engine": "mjx-sweep", "device": _device_name(), "dtype": a["dtype"], "sweep": name,
           "batch": int(a["cases"]) + int(a["controls"]), "cases": int(a["cases"]),
           "steps_per_s": float(a["steps_per_s"]), "fig5_wall_s": wall - compile_s, "wall_s": wall,
           "compile_s": compile_s, "run_s": float(a["run_s"]), "steady_wall_s": float(a["steady_wall_s"]),
           "steady_compile_s": steady_compile_s,
           # the wall less every compile it measured (the rollout's and the steady states' waits, and the
           # steady states' first program lowered before them, since version 0.4.4; fig5_wall_s: the rollout's only)
           "wall_less_all_compile_s": wall - compile_s - steady_compile_s - prepare_compile_s,
           "prepare_compile_s": prepare_compile_s,
           "case_s_decided_per_wall_s": float(a["case_s_decided_per_wall_s"]), "steps_computed": int(a["steps_computed"]),
           "batch_sizes": json.loads(a["batch_sizes"]), "peak_bytes": _peak_bytes(),
           "peak_device_bytes": a.get("peak_device_bytes"), "sweep_set": list(overrides),
           "dt_s": float(a["dt_s"]) if "dt_s" in a else None, "dynamics": sw.variants[0].sim.dynamics,
           "contact_damping": sw.variants[0].sim.contact_damping,
           # engine.precompile: compile_s is the wait for compiles, compile_work_s their own sum
           "compile_work_s": float(a.get("compile_work_s", float("nan"))), "precompile": int(a.get("precompile", 0)),
           "precompile_misses": int(a.get("precompile_misses", 0)), "unroll": int(sw.spec.engine.unroll),
           **{f"programs_{k}": int(a.get(f"programs_{k}", 0)) for k in program_store.COUNTS},
           "steady_precompile_misses": int(a.get("steady_precompile_misses", 0)),
           **{k: float(a.get(k, float("nan"))) for k in ("prepare_s", "steady_call_s", "cases_s", "rollout_wall_s")},
           "write_s": wall - float(a.get("wall_s", float("nan"))),  # results, boundaries, the plot
           # the results' contents (this process) and their Dataset (where they were written), inside write_s
           "build_s": float(a.get("contents_s", float("nan"))) + json.loads(a.get("write_phases_s", "{}")).get("build", 0.0),
           # wait (for the writer's or the imports), build, save, boundaries, plot; where: process or inline
           "write_phases_s": json.loads(a.get("write_phases_s", "{}")),
           "xla_flags": os.environ.get("XLA_FLAGS", "")}
    return row


def search_at_horizon(spec_path: str, generations: int, overrides: dict, horizon_s: float | None = None):
    """The search ``spec_path`` cut to ``generations`` generations at its last horizon (or ``horizon_s``) from the
    first generation (so every generation simulates the same: the whole population in the modes of that
    horizon), with the walker ``overrides`` (``--set``) added to the spec's own: a loaded ``Calibration``."""
    import dataclasses

    from mjx_walker.experiments import calibrate

    calib = calibrate.load_spec(spec_path)
    h = calib.spec.horizons_s[-1] if horizon_s is None else float(horizon_s)
    # the modes of that horizon in the search (from the last horizon's: all four, whatever modes_from_horizon_s)
    modes_from = calib.spec.modes_from_horizon_s if horizon_s is not None else min(calib.spec.modes_from_horizon_s, h)
    spec = dataclasses.replace(calib.spec, max_generations=generations, horizons_s=(h,),
                               modes_from_horizon_s=modes_from, stop_on_accept=False,
                               overrides={**calib.spec.overrides, **overrides})
    return dataclasses.replace(calib, spec=spec)


def calibrate_row(spec_path: str, generations: int, overrides: dict, log=None, horizon_s: float | None = None) -> dict:
    """The ``calibrate`` row: the generations of :func:`search_at_horizon`; the first generation's wall includes
    the compile, the later ones' are the generation time."""
    import csv

    from mjx_walker.experiments import calibrate

    calib = search_at_horizon(spec_path, generations, overrides, horizon_s)
    spec, h = calib.spec, calib.spec.horizons_s[0]
    with tempfile.TemporaryDirectory(prefix="bench-calibrate-") as d:
        calibrate.calibrate([calib], d, log=log or (lambda m: None))
        with open(Path(d) / "history.csv") as fh:
            hist = list(csv.DictReader(fh))
    walls = [float(r["wall_s"]) for r in hist]
    gens = np.diff([0.0] + walls)
    later = gens[1:] if len(gens) > 1 else gens
    cases = int(hist[-1]["cases"])
    return {"engine": "mjx-calibrate", "device": _device_name(), "dtype": str(np.dtype(walker.native_dtype())),
            "spec": str(spec_path), "batch": cases, "generations": len(gens), "horizon_s": h,
            "n_modes": int(hist[-1]["n_modes"]), "population": spec.population,
            "first_generation_s": float(gens[0]), "generation_s": float(np.median(later)),
            "generation_s_each": [float(g) for g in gens], "sim_s_per_wall_s": float(hist[-1]["sim_s_per_wall_s"]),
            # each generation's ask (candidates' configs), prepare (their batch), rollout and gait metrics
            **{f"{k}_each": [float(r[k]) for r in hist if r.get(k) not in (None, "")]
               for k in ("ask_s", "prepare_s", "rollout_s", "metrics_s")},
            "overrides": {**calib.spec.overrides}, "xla_flags": os.environ.get("XLA_FLAGS", "")}


def cpu_row(batch: int, seconds: float, devices: int, overrides: dict | None = None) -> dict:
    """MJX on CPU over ``devices`` forced host devices (the raw rows' config ``overrides``, with the XLA
    backend), measured in a fresh subprocess."""
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               XLA_FLAGS=f"--xla_force_host_platform_device_count={devices} " + os.environ.get("XLA_FLAGS", ""))
    over = dict(overrides or {}, **{"sim.backend": "xla"})
    code = ("import json,sys,jax; jax.config.update('jax_enable_x64', True); from mjx_walker import bench, config; "
            f"over = json.loads({json.dumps(json.dumps(over))}); "
            f"print('ROW', json.dumps(bench.raw_row(config.load_config(None, over), {batch}, {seconds})))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=3600)
    m = re.search(r"^ROW (.*)$", out.stdout, re.M)
    if out.returncode or not m:
        raise RuntimeError(f"cpu row failed: {out.stderr[-2000:]}")
    row = json.loads(m.group(1))
    row.update(engine="mjx-cpu", cpu_devices=devices)
    return row


def _sample_cases(sw, out_dir: Path, n: int, rng: np.random.Generator):
    """(cases, indices, mjx outcomes) of ``n`` grid cases of a finished sweep: half next to a limit."""
    from mjx_walker.io import results
    from mjx_walker.experiments import sweep

    ds = results.open_results(out_dir)
    st = results.load_steady(Path(out_dir) / "steady.npz", ds.attrs["fingerprint"])
    cases = sweep.make_cases(sw, st)
    oc = ds["outcome"].values.reshape(-1)
    grid = np.asarray(oc).reshape(ds["outcome"].shape)
    near = np.zeros_like(grid, bool)  # a neighbour along magnitude has another outcome
    near[..., 1:] |= grid[..., 1:] != grid[..., :-1]
    near[..., :-1] |= grid[..., 1:] != grid[..., :-1]
    near = near.reshape(-1)
    a = rng.choice(np.flatnonzero(near), size=min(n // 2, int(near.sum())), replace=False) if near.any() else []
    b = rng.choice(np.flatnonzero(~near), size=min(n - len(a), int((~near).sum())), replace=False)
    idx = np.concatenate([np.asarray(a, int), np.asarray(b, int)])
    return cases, idx, oc[idx], near[idx]


def mujoco_c_rows(sw, out_dir: Path | None, processes: int, seconds: float, rng, compiled: bool = True) -> list[dict]:
    """MuJoCo C throughput (one process per core) and, with a finished sweep, outcome agreement.
    ``compiled``: the controller compiled with numba (``baseline_numba``, engine ``mujoco-c-numba``), else in
    numpy (``baseline``, engine ``mujoco-c``)."""
    if compiled:
        from mjx_walker.experiments import baseline_numba as baseline
    else:
        from mjx_walker.experiments import baseline
    engine_name = "mujoco-c-numba" if compiled else "mujoco-c"

    cfg = sw.variants[0] if sw is not None else config_mod.load_config(None)
    dt = cfg.sim.dt_s
    rows = []
    if sw is not None and out_dir is not None:
        cases, idx, mjx_out, near = _sample_cases(sw, out_dir, 2 * processes, rng)
        pairs = [(jax.tree_util.tree_map(lambda x: np.asarray(x)[i], cases.p),
                  jax.tree_util.tree_map(lambda x: np.asarray(x)[i], cases.s)) for i in idx]
        steps = int(cases.onset_steps.max()) + cases.horizon_steps
        r = baseline.throughput(cfg, pairs, steps, processes)
        c_out = np.asarray(r["outcomes"])
        agree = c_out == mjx_out
        rows.append({"engine": engine_name, "device": f"cpu-{os.cpu_count()}core", "dtype": "float64",
                     "batch": processes, "steps_per_s": r["steps_per_s"], "per_process_steps_per_s":
                     r["per_process_steps_per_s"], "wall_s": r["wall_s"], "cases": len(idx),
                     "outcome_agreement": float(agree.mean()), "disagree_near_limit": int((~agree & near).sum()),
                     "disagree_far": int((~agree & ~near).sum()), "sample_near_limit": int(near.sum()),
                     "sweep": sw.spec.title})
    else:
        w = walker.make_walker(cfg)
        p = walker.params_from_config(cfg, xp=np)
        s = jax.device_get(walker.init_state(w, jax.tree_util.tree_map(np.asarray, p)))
        steps = int(round(seconds / dt))
        r = baseline.throughput(cfg, [(p, s)] * processes, steps, processes)
        rows.append({"engine": engine_name, "device": f"cpu-{os.cpu_count()}core", "dtype": "float64",
                     "batch": processes, "steps_per_s": r["steps_per_s"],
                     "per_process_steps_per_s": r["per_process_steps_per_s"], "wall_s": r["wall_s"]})
    return rows


CPU_ENGINES = ("mujoco-c-numba", "mujoco-c", "mjx-cpu")
"""The CPU rows a GPU row is compared with (best of them, same host, same run)."""


def best_cpu_ratio(rows: list[dict]) -> dict | None:
    """The ``ratio`` row: the best raw GPU (or this device's) steps/s over the best CPU row's, or None."""
    raw = [r for r in rows if r["engine"] == "mjx"]
    cpu = [r for r in rows if r["engine"] in CPU_ENGINES]
    if not raw or not cpu:
        return None
    b, c = max(raw, key=lambda r: r["steps_per_s"]), max(cpu, key=lambda r: r["steps_per_s"])
    return {"engine": "ratio", "device": b["device"], "batch": b["batch"], "steps_per_s": b["steps_per_s"],
            "best": f"mjx {b.get('backend', 'xla')} batch {b['batch']}", "best_cpu": f"{c['engine']} x {c['batch']}",
            "cpu_steps_per_s": c["steps_per_s"], "ratio": b["steps_per_s"] / c["steps_per_s"]}


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:,.3g}" if abs(v) < 1e4 else f"{v:,.0f}"
    return str(v)


def table(rows: list[dict]) -> str:
    cols = ["engine", "dynamics", "backend", "device", "dtype", "dt_s", "batch", "steps_per_s", "us_per_step",
            "case_s_decided_per_wall_s", "fig5_wall_s", "horizon_s", "generation_s", "compile_s", "peak_bytes", "outcome_agreement", "ratio"]
    lines = [" | ".join(cols), " | ".join("---" for _ in cols)]
    for r in rows:
        lines.append(" | ".join(_fmt(r.get(c)) for c in cols))
    return "\n".join(lines)


def main(args) -> list[dict]:
    """The ``bench`` command (see the module docstring)."""
    out = Path(args.out) if args.out else (Path("benchmarks") / "results" /
                                          f"{datetime.date.today().isoformat()}-{re.sub(r'[^A-Za-z0-9]+', '-', _device_name()).strip('-')}.json")
    from mjx_walker.config.outputs import check_file_target

    check_file_target(out)
    # The sweep row's writer process starts with the command, as `mjx-walker sweep` starts it, when the sweep
    # row comes first; after raw rows it starts with the sweep row (its imports would run beside the raw rows).
    from mjx_walker.io import writer as writer_mod

    writer = writer_mod.started_if_gpu() if args.sweep and args.batches is not None and not args.batches else None
    try:
        return _main(args, out, writer)
    finally:
        if writer is not None:
            writer.close()


def _main(args, out: Path, writer) -> list[dict]:
    overrides = dict(config_mod.parse_override(t) for t in getattr(args, "set", []))
    cfg = config_mod.load_config(None, overrides)
    sweep_set = tuple(getattr(args, "sweep_set", None) or ())
    if args.sweep:  # loaded (and so validated) before anything runs
        from mjx_walker.experiments import sweep as sweep_mod

        sw = sweep_mod.load(args.sweep, sweep_set)
    else:
        sw = None
    if getattr(args, "calibrate", None):  # loaded (and so validated) before anything runs
        from mjx_walker.experiments import calibrate

        calibrate.load_spec(args.calibrate)
    nproc = os.cpu_count() if args.mujoco_c is None else args.mujoco_c
    if nproc:
        if cfg.sim.contact_damping == "implicit" or (sw is not None and sw.variants[0].sim.contact_damping == "implicit"):
            raise ConfigError("--mujoco-c with sim.contact_damping = implicit: the MuJoCo C baseline steps the ground "
                              "dampers explicitly (mj_step), so it is not the same integrator; pass --mujoco-c 0")
        from mjx_walker.experiments import baseline

        for what, c in (("--set", cfg), ("the --sweep row", sw.variants[0] if sw is not None else None)):
            try:  # the baselines' own rule, on the walker's parameters, before anything runs
                if c is not None:
                    baseline.refuse_unsupported(walker.params_from_config(c, xp=np))
            except ValueError as exc:
                raise ConfigError(f"--mujoco-c with {what}'s walker: it has a feedforward pattern, delays, activation "
                                  f"dynamics or the trunk term, which the MuJoCo C baseline does not model ({exc}; "
                                  "allowed: feedforward.harmonics = 0, delays.* = 0, activation.dynamics = false, "
                                  "trunk.feedback = false); pass --mujoco-c 0") from None
    rows: list[dict] = []
    meta = {"mjx_walker_version": __version__, "jax_version": jax.__version__, "host": platform.node(),
            "cpu_count": os.cpu_count(), "date": datetime.datetime.now().isoformat(timespec="seconds")}
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))

    def save():
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps([dict(r, **meta) for r in rows], indent=2, default=float) + "\n")

    batches = args.batches if args.batches is not None else (
        [1, 1024, 4096, 16384, 32768, 65536] if jax.default_backend() != "cpu" else [1, 16, 64])
    for b in batches:
        rows.append(raw_row(cfg, b, args.seconds, getattr(args, "unroll", 1)))
        log(table(rows[-1:]))
        save()
    run_dir = None
    if sw is not None:
        run_dir = Path(args.sweep_out) if getattr(args, "sweep_out", None) else Path(tempfile.mkdtemp(prefix="bench-sweep-"))
        from mjx_walker.io import writer as writer_mod

        rows.append(sweep_row(args.sweep, sw, run_dir, log, sweep_set,
                              writer if writer is not None else writer_mod.started_if_gpu()))
        log(table(rows[-1:]))
        save()
    if getattr(args, "calibrate", None):
        for h in getattr(args, "calibrate_horizons", None) or [None]:
            rows.append(calibrate_row(args.calibrate, args.generations, overrides, None if args.quiet else log, h))
            log(table(rows[-1:]))
            save()
    for n in getattr(args, "cpu_devices", None) or []:
        rows.append(cpu_row(getattr(args, "cpu_batch", 256), args.seconds, n, overrides))
        log(table(rows[-1:]))
        save()
    if nproc:
        rows.extend(mujoco_c_rows(sw, run_dir, nproc, args.seconds, np.random.default_rng(0), compiled=True))
        save()
        if getattr(args, "mujoco_c_numpy", False):
            rows.extend(mujoco_c_rows(sw, run_dir, nproc, args.seconds, np.random.default_rng(0), compiled=False))
            save()
    ratio = best_cpu_ratio(rows)
    if ratio is not None:
        rows.append(ratio)
        save()
        print(f"best raw ({ratio['best']}) / best CPU row ({ratio['best_cpu']}, same host): {ratio['ratio']:.0f}x")
    print(table(rows))
    print(f"wrote {out}")
    return rows
