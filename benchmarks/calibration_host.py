"""The host's share of a calibration generation, without a GPU: `configs/calibrate.toml`'s search at its last
horizon (population 512 x 4 modes, 60 s), with the rollout replaced by a stand-in that returns at once,
every case walking to the end and every recorded case holding the record of one real walk (the default
walker's last 11 s, walked here first on the CPU). What is left per generation is the host's work: the
candidates' configs (ask), their parameters and batch (prepare), their gait metrics, the tell and the
outputs. Prints a table and writes a JSON results file.

    python benchmarks/calibration_host.py --generations 6 --out benchmarks/results/DATE-cpu-calibration-host.json

It runs the package it imports (a checkout's, e.g. an older commit's, with PYTHONPATH); the per-phase
columns are those the search's ``history.csv`` has (none before they were added).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import platform
import tempfile
import time
import types
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def stand_in_record(seconds: float = 12.0, every: int = 5) -> tuple[dict, float]:
    """The lean record (samples every ``every`` steps) of the default walker's last ``seconds - 1`` s of a
    walk of ``seconds`` s, on the CPU, and its dt."""
    from mjx_walker import config as config_mod
    from mjx_walker import engine
    from mjx_walker.model import walker

    cfg = config_mod.load_config(ROOT / "configs" / "default.toml",
                                 {"sim.dynamics": "planar", "sim.dt_s": 0.001, "sim.contact_damping": "implicit"})
    w = walker.make_walker(cfg)
    n = int(round(seconds / w.dt))
    p = engine.batch([walker.params_from_config(cfg, stop_s=seconds, xp=np)])
    rec = engine.Recorder(every, engine.lean_sample, from_step=int(round(1.0 / w.dt)), cases=(0,))
    res = engine.rollout(w, p, engine.init_batch(w, p), n, chunk_steps=int(round(1.0 / w.dt)), recorder=rec)
    if int(np.asarray(res.state.outcome)[0]) != 0:
        raise RuntimeError("the default walker fell: no stand-in record")
    return {k: np.asarray(v[0]) for k, v in res.records.items()}, w.dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--generations", type=int, default=6)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    from mjx_walker import engine
    from mjx_walker.experiments import calibrate

    one, dt = stand_in_record()

    def rollout(w, p, s, total, chunk_steps=None, recorder=None, progress=None, programs=None, **kw):
        B = int(np.shape(p.reset_mode)[0])
        shift = total - int(one["step"][-1])  # the walk's samples as the run's last ones
        recs = {k: np.repeat(v[None], len(recorder.cases), 0) for k, v in one.items()}
        for k in ("step", "last_touchdown", "last_liftoff"):
            recs[k] = np.where(recs[k] >= 0, recs[k] + shift, recs[k])
        state = types.SimpleNamespace(outcome=np.zeros(B, np.int32), outcome_step=np.full(B, -1),
                                      push_at=np.full(B, -1))
        return types.SimpleNamespace(state=state, records=recs,
                                     info={"wall_s": 0.0, "run_s": 0.0, "steps_computed": B * total})

    engine.rollout, engine.init_batch = rollout, (lambda w, p, *a, **k: None)
    calibrate._kept_programs = lambda *a, **k: None
    calib = calibrate.load_spec(ROOT / "configs" / "calibrate.toml")
    h = calib.spec.horizons_s[-1]
    spec = dataclasses.replace(calib.spec, max_generations=args.generations, horizons_s=(h,),
                               modes_from_horizon_s=min(calib.spec.modes_from_horizon_s, h), stop_on_accept=False,
                               overrides={**calib.spec.overrides, "sim.dynamics": "planar", "sim.dt_s": dt,
                                          "sim.contact_damping": "implicit"})
    calib = dataclasses.replace(calib, spec=spec)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        calibrate.calibrate([calib], d, log=lambda m: None)
        total = time.perf_counter() - t0
        hist = list(csv.DictReader(open(Path(d) / "history.csv")))
    gens = np.diff([0.0] + [float(r["wall_s"]) for r in hist])
    cols = [c for c in ("ask_s", "prepare_s", "metrics_s") if c in hist[0]]
    print("generation | host s | " + " | ".join(cols))
    for i, (g, r) in enumerate(zip(gens, hist)):
        print(f"{i + 1} | {g:.3f} | " + " | ".join(f"{float(r[c]):.3f}" for c in cols))
    later = gens[1:]
    print(f"median of generations 2-{len(gens)}: {np.median(later):.3f} s")
    row = {"what": "host share of a calibration generation (configs/calibrate.toml, 512 x 4 modes at 60 s; "
                   "stand-in rollout)", "generation_s_each": gens.tolist(), "generation_s": float(np.median(later)),
           **{f"{c}_each": [float(r[c]) for r in hist] for c in cols}, "total_s": total,
           "cases": int(hist[-1]["cases"]), "host": platform.node(), "cpu_count": os.cpu_count(),
           "jax_version": jax.__version__, "date": time.strftime("%Y-%m-%dT%H:%M:%S")}
    if args.out:
        Path(args.out).write_text(json.dumps(row, indent=2) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
