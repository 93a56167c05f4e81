"""Boundary search (``method = "bisect"`` in a sweep file): the grid's limits refined by multisection.

Round 0 is the sweep's own grid. For every (walker, axes, mode, timing, push axes) and direction, the
limit found so far is the largest push survived contiguously from zero (``results.boundaries``), and
its bracket is (that push, the next larger push tried, which did not survive). Every round cuts each
bracket wider than ``bisect.tolerance_N`` into ``bisect.points + 1`` equal parts and tries the
``points`` pushes inside it, all brackets of the round in one batched rollout (the same engine,
compaction, early acceptance and checkpoints as the grid). Each probe starts from the same steady
state and is timed like the grid case at that (mode, timing), so a probe differs from a grid case in
its magnitude alone. After ``rounds`` rounds a bracket is ``grid step / (points + 1)^rounds`` wide.

A limit is a single number only where survival is contiguous in magnitude. Where a larger push
survived after a smaller one failed (on the grid or among the probes), ``boundaries.csv`` says so
(``*_contiguous = False``) and the search refines the first failure's bracket, the limit as defined.
Brackets of a (walker, mode) whose steady state or control failed (``baseline_ok = 0``), and limits
not bracketed by the grid (every push of that direction survived), are not refined.

Each finished round is saved (``round-K.npz``, with the run's fingerprint, deleted once ``results.nc``
holds it); an interrupted round resumes from its checkpoint, and a resumed run skips the rounds already
done (a round file is used only if it holds exactly the brackets planned).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from mjx_walker import engine
from mjx_walker.engine import progress
from mjx_walker.config.outputs import atomic_write
from mjx_walker.config.schema import integer, number
from mjx_walker.analysis.limits import DIRECTIONS, boundaries, key_dims



@dataclasses.dataclass(frozen=True)
class BisectSpec:
    """The ``[bisect]`` table of a sweep file (``method = "bisect"``)."""

    rounds: int = integer(1, 20, "", "refinement rounds after the grid", default=2)
    points: int = integer(1, 63, "", "pushes tried inside each bracket per round (it shrinks by points + 1)",
                          default=4)
    tolerance_N: float = number(0, 10000, "N", "a bracket this narrow or narrower is not refined", lo_open=True,
                                default=1.0)


def plan(ds, spec: BisectSpec) -> list[tuple[tuple, int, np.ndarray]]:
    """The next round's probes: ``(limit index, direction index, magnitudes)`` per bracket to refine:
    the brackets of :func:`mjx_walker.analysis.limits.boundaries` wider than ``tolerance_N`` (good baselines only)."""
    shape = tuple(ds.sizes[d] for d in key_dims(ds))
    j = np.arange(1, spec.points + 1)
    out = []
    for idx, row in zip(np.ndindex(*shape), boundaries(ds)):
        if not row["baseline_ok"]:
            continue
        for d, side in enumerate(("lower", "upper")):
            lo, hi = row[f"{side}_N"], row[f"{side}_fail_N"]
            if np.isfinite(hi) and abs(hi - lo) > spec.tolerance_N:
                out.append((idx, d, lo + (hi - lo) * j / (spec.points + 1)))
    return out


def _add_probes(ds, rounds: list[dict], spec: BisectSpec):
    """``ds`` with the probes of ``rounds`` as ``probe_magnitude_N`` / ``probe_outcome`` (key dims,
    direction, probe = round x point; NaN / -1 where a bracket was not refined in that round)."""
    import xarray as xr

    dims = key_dims(ds)
    shape = tuple(ds.sizes[d] for d in dims)
    n_probe = spec.rounds * spec.points
    pm = np.full(shape + (2, n_probe), np.nan)
    po = np.full(shape + (2, n_probe), -1, np.int8)
    for r, rd in enumerate(rounds):
        for k, (idx, d) in enumerate(zip(map(tuple, rd["idx"]), rd["direction"])):
            sl = slice(r * spec.points, (r + 1) * spec.points)
            pm[idx + (int(d), sl)] = rd["magnitude_N"][k]
            po[idx + (int(d), sl)] = rd["outcome"][k]
    ds = ds.assign_coords(direction=list(DIRECTIONS), probe=np.arange(n_probe))
    ds["probe_magnitude_N"] = xr.Variable(dims + ["direction", "probe"], pm,
                                          {"units": "N", "long_name": "pushes tried by the boundary search (round-major)"})
    ds["probe_outcome"] = xr.Variable(dims + ["direction", "probe"], po,
                                      {"flag_meanings": "survived fell unstable stalled", "missing_value": -1})
    return ds


def _round_file(out: Path, r: int) -> Path:
    return out / f"round-{r}.npz"


def _load_round(path: Path, fp: str, todo) -> dict | None:
    """A finished round of these inputs with exactly the brackets ``todo`` (else None: it is re-run)."""
    import zipfile

    try:
        z = np.load(path, allow_pickle=False)
        if str(z["fingerprint"]) != fp:
            return None
        rd = {k: np.asarray(z[k]) for k in ("idx", "direction", "magnitude_N", "outcome", "steps", "wall_s", "compile_s")}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    same = (len(rd["idx"]) == len(todo) and all(
        tuple(i) == idx and int(d_) == d and np.allclose(m_, m) for i, d_, m_, (idx, d, m) in
        zip(rd["idx"].tolist(), rd["direction"], rd["magnitude_N"], todo)))
    return rd if same else None


def remove_rounds(out: Path, n: int) -> None:
    """Delete the round files once ``results.nc`` holds them."""
    for r in range(1, n + 1):
        _round_file(out, r).unlink(missing_ok=True)


def run(sw, cases, ds, w, out: Path, fp: str, chunk: int, resume: bool, progress_bar: bool, log):
    """Refine ``ds`` (the grid's results) by ``sw.spec.bisect.rounds`` rounds; returns ``ds`` with the probes."""
    spec = sw.spec.bisect
    dims = key_dims(ds)
    grid_shape = sw.shape
    mag_axis = sw.dims.index("magnitude_N")
    rounds: list[dict] = []
    for r in range(spec.rounds):
        ds_r = _add_probes(ds, rounds, spec)
        todo = plan(ds_r, spec)
        if not todo:
            log(f"bisect: every bracket is within {spec.tolerance_N:g} N after {r} round(s)")
            break
        f = _round_file(out, r + 1)
        done_round = _load_round(f, fp, todo) if (resume and f.is_file()) else None
        if done_round is None:
            done_round = _run_round(sw, cases, w, todo, dims, grid_shape, mag_axis, out, fp, chunk, r + 1,
                                    resume, progress_bar, log)
        rounds.append(done_round)
    ds = _add_probes(ds, rounds, spec)
    wall = float(sum(float(rd["wall_s"]) for rd in rounds))
    comp = float(sum(float(rd["compile_s"]) for rd in rounds))
    ds.attrs.update({"method": "bisect", "bisect_rounds": len(rounds),
                     "bisect_cases": int(sum(rd["magnitude_N"].size for rd in rounds)),
                     "bisect_steps": int(sum(int(rd["steps"]) for rd in rounds)),
                     "bisect_wall_s": wall, "bisect_compile_s": comp,
                     # the whole run: the grid's times plus the rounds'
                     "wall_s": float(ds.attrs["wall_s"]) + wall, "compile_s": float(ds.attrs["compile_s"]) + comp})
    return ds


def _run_round(sw, cases, w, todo, dims, grid_shape, mag_axis, out, fp, chunk, r, resume, progress_bar, log):
    """One round: every probe of ``todo`` from its grid case's steady state, in one batched rollout."""
    t0 = time.perf_counter()
    spec = sw.spec
    pts = spec.bisect.points
    tmpl, mags, scale = [], [], []
    for idx, _d, m in todo:
        full = list(idx)
        full.insert(mag_axis, 0)  # any magnitude of the grid: same walker, mode, timing, push axes
        flat = int(np.ravel_multi_index(tuple(full), grid_shape))
        tmpl.extend([flat] * pts)
        mags.extend(m.tolist())
        scale.extend([sw.magnitude_scale[sw.variant_index[flat // _per_variant(sw)][0]]] * pts)
    tmpl = np.asarray(tmpl)
    p = engine.take(cases.p, tmpl)
    p = p.replace(push_force=(np.asarray(mags) * np.asarray(scale)).astype(p.push_force.dtype))
    s = engine.take(cases.s, tmpl)
    log(f"bisect round {r}: {len(todo)} brackets x {pts} pushes = {len(tmpl)} cases")
    steps = int(np.max(np.asarray(p.stop_step) - np.asarray(s.step)))
    bar = progress.Bar(f"bisect {r}", enabled=progress_bar)
    try:
        res = engine.rollout(w, p, s, steps, chunk_steps=chunk, compact=spec.engine.compact, progress=bar,
                             checkpoint=out / f"checkpoint-round-{r}.npz", checkpoint_s=spec.engine.checkpoint_s,
                             resume=resume, fingerprint=f"{fp}|round-{r}", unroll=spec.engine.unroll)
    finally:
        bar.close()
    rd = {"idx": np.asarray([idx for idx, _d, _m in todo], np.int64).reshape(len(todo), len(dims)),
          "direction": np.asarray([d for _i, d, _m in todo], np.int8),
          "magnitude_N": np.asarray(mags, float).reshape(len(todo), pts),
          "outcome": np.asarray(res.state.outcome, np.int8).reshape(len(todo), pts),
          "steps": np.asarray(res.info["steps_computed"]), "wall_s": np.asarray(time.perf_counter() - t0),
          "compile_s": np.asarray(res.info["compile_s"])}

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, fingerprint=np.asarray(fp), **rd)
    atomic_write(_round_file(out, r), write)
    (out / f"checkpoint-round-{r}.npz").unlink(missing_ok=True)
    return rd


def _per_variant(sw) -> int:
    """Grid cases per walker variant (all modes, timings, magnitudes, push axes)."""
    return int(np.prod(sw.shape[1 + len(sw.axes):]))
