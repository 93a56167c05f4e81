"""Where a calibration generation's rollout time goes: `configs/calibrate.toml`'s first generation at its last
horizon (population 512 x 4 modes, 60 s after 5 s of settling: the `bench --calibrate` row's batch), run

- through the engine (``engine.rollout``, as ``calibrate.evaluate_jobs`` runs it, its kernel's block the
  default, ``kernel.default_block``), with and without the next chunk queued ahead: each chunk's phases
  (the call, the wait for its outcome, the host's bookkeeping) and the whole rollout's wall;
- as the fused chunk alone (``jax.jit`` of ``kernel.make_fused_chunk``), chained ``--repeats`` times, for
  each cases-per-program block (``--blocks``), chunk length (``--chunks``, steps) and with or without the
  generation's recorder: the milliseconds a chunk and the microseconds a step.

The variants are lowered one after another and compiled side by side in threads. Prints a table and
writes a JSON results file.

    python benchmarks/calibration_rollout.py --set sim.dynamics=planar --set sim.dt_s=0.001 \\
        --set sim.contact_damping=implicit --set sim.backend=pallas --blocks 128 32 --out FILE
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def generation_batch(spec_path: str, overrides: dict, population: int | None = None, horizon_s: float | None = None,
                     after: int = 0):
    """The walker, batch and recorder of the search's generation ``after + 1`` at its last horizon (bench's row,
    ``bench.search_at_horizon``; ``population``, ``horizon_s``: other sizes, for a quick check)."""
    from mjx_walker.experiments import bench, calibrate

    calib = bench.search_at_horizon(spec_path, after, overrides, horizon_s)
    spec = dataclasses.replace(calib.spec, population=population or calib.spec.population)
    calib = dataclasses.replace(calib, spec=spec)
    if after:  # the search's first generations run first: a later generation has more walkers to the end
        import tempfile

        with tempfile.TemporaryDirectory(prefix="calibration-rollout-") as d:
            calibrate.calibrate([calib], d, log=lambda m: None)
            st = calibrate._load_states(calib, [spec.seed], [Path(d)], True, lambda m: None)[0]
    else:
        st = calibrate._fresh(calib, spec.seed)
    jobs, _, _ = calibrate._ask([calib], [st], [0])
    w = calibrate.search_walker(calib)
    p, s, total, rec = calibrate.job_batch(w, jobs, spec.record_last_s, spec.record_interval_s)
    return w, p, s, total, rec


def engine_rows(w, p, s, total, rec, repeats: int) -> list[dict]:
    """The generation's rollout through the engine, ``repeats`` times with its programs kept (the first compiles),
    each with the next chunk queued before the host waits for the one running (the fused backend's default) and
    without."""
    from mjx_walker import engine
    from mjx_walker.engine.kernel import default_block

    chunk = engine.default_chunk(total, w.dt, rec)
    prog = engine.Programs(w, chunk, rec, (), 1)
    rows = []
    try:
        for r, ahead in [(r, a) for r in range(repeats) for a in (True, False)]:
            t0 = time.perf_counter()
            res = engine.rollout(w, p, s, total, chunk_steps=chunk, recorder=rec, programs=prog, queue_ahead=ahead)
            wall = time.perf_counter() - t0
            ph = np.asarray(res.info["chunk_phases"])  # call, wait, host, after (s) per chunk
            rows.append({"what": "engine", "repeat": r, "queue_ahead": ahead, "block": default_block(int(np.shape(s.step)[0])),
                         "cases": int(np.shape(s.step)[0]), "chunk_steps": chunk,
                         "chunks": res.info["chunks"], "wall_s": wall, "compile_s": res.info["compile_s"],
                         "run_s": res.info["run_s"], "us_per_step": 1e6 * res.info["run_s"] / (res.info["chunks"] * chunk),
                         "median_call_ms": 1e3 * float(np.median(ph[:, 0])), "median_wait_ms": 1e3 * float(np.median(ph[:, 1])),
                         "median_host_ms": 1e3 * float(np.median(ph[:, 2])), "sum_host_s": float(ph[:, 2:].sum()),
                         "chunk_run_s": res.info["chunk_run_s"],
                         "active_per_chunk": res.info["active_per_chunk"], "chunk_phases": res.info["chunk_phases"],
                         "setup_s": res.info["loop_start_t"] - res.info["start_t"],
                         "loop_s": res.info["loop_end_t"] - res.info["loop_start_t"],
                         "finish_s": res.info["start_t"] + res.info["wall_s"] - res.info["loop_end_t"],
                         "phase_sums_s": np.asarray(res.info["chunk_phases"]).sum(0).round(4).tolist(),
                         "queued_ahead_n": res.info["queued_ahead"], "walking": int(np.sum(np.asarray(res.state.outcome) == 0))})
            print(json.dumps({k: v for k, v in rows[-1].items() if k not in ("chunk_run_s", "active_per_chunk", "chunk_phases")}),
                  flush=True)
    finally:
        prog.close(wait=False)
    return rows


def kernel_rows(w, p, s, rec, blocks, chunks, recorders, repeats: int) -> list[dict]:
    """The fused chunk alone for every (block, chunk, recorder) variant: compiled side by side, then each chained
    ``repeats`` times from the generation's initial states."""
    from mjx_walker import engine
    from mjx_walker.engine.kernel import make_fused_chunk
    from mjx_walker.engine.programs import walker_constants

    host_p = jax.device_get(p)
    consts = walker_constants(w, host_p)
    dp, ds = jax.device_put(p), jax.device_put(s)
    variants, lowered = [], []
    for blk in blocks:
        for ch in chunks:
            for with_rec in recorders:
                r = engine.Recorder(rec.every, rec.fn) if (with_rec and rec is not None) else None
                fn = jax.jit(make_fused_chunk(w, ch, r, (), block=blk, constants=consts))
                t0 = time.perf_counter()
                lowered.append(fn.lower(dp, ds, None))
                variants.append({"block": blk, "chunk_steps": ch, "recorder": r is not None,
                                 "lower_s": time.perf_counter() - t0})
                print(f"lowered block {blk} chunk {ch} recorder {r is not None}: {variants[-1]['lower_s']:.1f} s", flush=True)

    def comp(lo):
        t0 = time.perf_counter()
        return lo.compile(), time.perf_counter() - t0

    with concurrent.futures.ThreadPoolExecutor(len(lowered)) as pool:
        compiled = list(pool.map(comp, lowered))
    rows = []
    for v, (fn, cs) in zip(variants, compiled):
        st, times = ds, []
        for _ in range(repeats):
            t0 = time.perf_counter()
            st, _, recs = fn(dp, st, None)
            jax.block_until_ready((st, recs))
            times.append(time.perf_counter() - t0)
        later = times[1:] or times
        row = dict(v, what="kernel", cases=int(np.shape(s.step)[0]), compile_s=cs, first_ms=1e3 * times[0],
                   median_ms=1e3 * float(np.median(later)), us_per_step=1e6 * float(np.median(later)) / v["chunk_steps"],
                   each_ms=[round(1e3 * t, 3) for t in times])
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", default=str(ROOT / "configs" / "calibrate.toml"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--blocks", type=int, nargs="*", default=[128, 32])
    ap.add_argument("--chunks", type=int, nargs="*", default=[1000])
    ap.add_argument("--recorder", choices=("with", "without", "both"), default="both")
    ap.add_argument("--repeats", type=int, default=6)
    ap.add_argument("--engine-repeats", type=int, default=3)
    ap.add_argument("--population", type=int, default=None, help="another population (a quick check)")
    ap.add_argument("--horizon", type=float, default=None, help="another horizon, s (a quick check)")
    ap.add_argument("--after", type=int, default=0, help="generations of the search run first (0: the first)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from mjx_walker import cli
    from mjx_walker.experiments import bench

    overrides = cli._overrides(args.set)
    w, p, s, total, rec = generation_batch(args.spec, overrides, args.population, args.horizon, args.after)
    print(f"{int(np.shape(s.step)[0])} cases, {total} steps, dt {w.dt}, backend {w.backend}", flush=True)
    rows = engine_rows(w, p, s, total, rec, args.engine_repeats)
    recorders = {"with": [True], "without": [False], "both": [True, False]}[args.recorder]
    if args.blocks:
        rows += kernel_rows(w, p, s, rec, args.blocks, args.chunks, recorders, args.repeats)
    print(f"\n{'what':8s} {'ahead':>5s} {'block':>5s} {'chunk':>6s} {'rec':>5s} {'wall s':>7s} {'ms/chunk':>9s} "
          f"{'us/step':>8s}")
    for r in rows:
        ms = r["median_ms"] if "median_ms" in r else 1e3 * r["run_s"] / max(r["chunks"], 1)
        print(f"{r['what']:8s} {str(r.get('queue_ahead', '')):>5s} {str(r.get('block', '')):>5s} {r['chunk_steps']:6d} "
              f"{str(r.get('recorder', '')):>5s} {r.get('wall_s', float('nan')):7.3f} {ms:9.2f} {r['us_per_step']:8.2f}")
    out = {"what": __doc__.split("\n\n")[0], "device": bench._device_name(), "platform": platform.node(),
           "overrides": overrides, "steps": total, "after_generations": args.after, "rows": rows}
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
