"""Sweep results: one labelled netCDF file per run (``results.nc``, opened with ``xarray.open_dataset``).

Dimensions: ``config`` (walker configs), one per ``[[axis]]`` over walker parameters (named by its
key, e.g. ``controller.kappa``), ``mode``, ``timing_pct``, ``magnitude_N``, one per push axis
(``push.duration_s``), and ``contact`` (the first right heel contacts after the push). Per case:

============================  =====================================================================
``outcome``                   0 survived, 1 fell, 2 unstable (numerics: neither), 3 stalled
``survived``                  1 where outcome is survived (a convenience of ``outcome == 0``)
``outcome_time_s``            time of the fall / stall / instability after the push onset (NaN: survived)
``fall_time_s``               the same for falls only
``min_hat_height_m``          lowest HAT centre-of-mass height from the push onset on
``strides_after_push``        right heel contacts from the push onset to the end (or the fall)
``contact_times_s``           right heel contacts within 5 s after the onset, s after the onset (NaN: none)
``phase_shift_pct``           once recovered: shift of the right heel contacts against the unpushed
                              control, % of the cycle, + later (delayed), in [-50, 50) (NaN: not recovered)
``recovered``                 1 if the last strides match the steady cycle (``[recovery]``)
``onset_s``, ``onset_pct``    the push onset actually used (a whole step) in s and % of the cycle
``baseline_ok``               1 if the (variant, mode) steady state converged and its control survived
``accepted_early``            1 if accepted as survived on the unperturbed orbit before the horizon
                              (``engine.accept_on_orbit``); ``decided_s``: when the outcome was decided
============================  =====================================================================

Per (config, walker axes, mode): ``cycle_s``, ``cycle_change_pct``, ``steady_converged``,
``steady_strides_s`` (stride durations after the switch). Attributes: the sweep file and the walker
configs (TOML text), package / jax / mujoco versions, device, dtype, wall times with and without
compile, case and step counts. Derived files (``boundaries.csv``, ``fig5.png``) are drawn from this
file alone (:func:`mjx_walker.io.plots.write_derived`, ``mjx-walker plot DIR``).
"""

from __future__ import annotations

import csv
import json
import platform
from pathlib import Path

import numpy as np

from mjx_walker import __version__
from mjx_walker.config import walker_config as config_mod
from mjx_walker.config.outputs import atomic_write
from mjx_walker.config.walker_config import ConfigError
from mjx_walker.model.codes import NO_STEP, Outcome, TALLY_CONTACTS
from mjx_walker.analysis.limits import boundaries  # noqa: F401 (part of this module's API)

OUTCOME_MEANINGS = "survived fell unstable stalled"
BOUNDARY_COLUMNS = ("config", "mode", "timing_pct", "lower_N", "upper_N", "lower_fail_N", "upper_fail_N",
                    "lower_contiguous", "upper_contiguous", "lower_bracketed", "upper_bracketed", "n_unstable",
                    "n_stalled", "baseline_ok")


def _xr():
    import xarray as xr

    return xr


def _versions() -> dict:
    import jax
    import mujoco

    return {"mjx_walker_version": __version__, "jax_version": jax.__version__, "mujoco_version": mujoco.__version__,
            "numpy_version": np.__version__, "python_version": platform.python_version()}


def _grid_shaped(cases, shape: tuple[int, ...]):
    """A function giving a per-case array (rows: the batch's cases, pushed ones first) the grid's
    ``shape`` (plus its own trailing axes). A shard's cases (``cases.grid_index``) are put at their grid
    places; the others hold NaN (floating point) or 0 (``in_shard`` says which are whose)."""
    n, where = cases.n_grid, getattr(cases, "grid_index", None)

    def R(x):
        x = np.asarray(x[:n])
        if where is None:
            return x.reshape(shape + x.shape[1:])
        full = np.full((int(np.prod(shape)),) + x.shape[1:], np.nan if x.dtype.kind in "fc" else 0, x.dtype)
        full[where] = x
        return full.reshape(shape + x.shape[1:])
    return R


def _case_variables(sw, st, cases, final) -> dict:
    """The per-case variables (name: (dims, values, attrs)) of the module's table."""
    spec, dt, n = sw.spec, sw.dt, cases.n_grid
    outc = np.asarray(final.outcome)
    ostep = np.asarray(final.outcome_step).astype(np.int64)
    pstart = np.asarray(cases.p.push_start).astype(np.int64)
    t_out = np.where(outc != Outcome.WALKING, (ostep - pstart) * dt, np.nan)
    hc_after = np.asarray(final.tally.hc_after).astype(np.int64)
    ct = np.where(hc_after >= 0, (hc_after - pstart[:, None]) * dt, np.nan)
    ct = np.where(ct <= 5.0 + 1e-9, ct, np.nan)
    T = np.where(np.isfinite(st.cycle_s), st.cycle_s, np.nan)[cases.steady_of]
    recent = np.asarray(final.tally.hc_recent).astype(np.int64)
    k = spec.recovery.strides
    strides = np.diff(recent[:, -(k + 1):], axis=1) * dt
    have = np.all(recent[:, -(k + 1):] > NO_STEP // 2, axis=1)
    recovered = (outc == Outcome.WALKING) & have & np.all(np.abs(strides / T[:, None] - 1) * 100
                                                          <= spec.recovery.tolerance_pct, axis=1)
    ctrl = cases.control_of
    ctrl_ok = (outc[ctrl] == Outcome.WALKING) & np.asarray(st.converged)[cases.steady_of[:n]]
    last, last_ctrl = recent[:n, -1], recent[ctrl, -1]
    shift = ((last - last_ctrl) * dt / T[:n] + 0.5) % 1.0 - 0.5
    phase = np.where(recovered[:n] & ctrl_ok, 100 * shift, np.nan)
    onset = cases.onset_steps[:n] * dt
    onset_pct = 100 * onset / T[:n]  # NaN where the mode has no measured cycle
    dims, R = sw.dims, _grid_shaped(cases, sw.shape)
    data = {
        "outcome": (dims, R(outc).astype(np.int8), {"flag_values": np.arange(4, dtype=np.int8),
                                                    "flag_meanings": OUTCOME_MEANINGS}),
        "survived": (dims, R(outc == Outcome.WALKING).astype(np.int8), {}),
        "outcome_time_s": (dims, R(t_out), {"units": "s", "long_name": "time of the outcome after the push onset"}),
        "fall_time_s": (dims, R(np.where(outc == Outcome.FELL, t_out, np.nan)), {"units": "s"}),
        "min_hat_height_m": (dims, R(np.asarray(final.tally.min_hat_z, np.float64)), {"units": "m"}),
        "strides_after_push": (dims, R(np.asarray(final.tally.n_hc_after)).astype(np.int32), {}),
        "contact_times_s": (dims + ("contact",), R(ct),
                            {"units": "s", "long_name": "right heel contacts after the push onset (first 5 s)"}),
        "phase_shift_pct": (dims, R(phase), {"units": "% of cycle", "long_name": "+: later than the unpushed gait"}),
        "recovered": (dims, R(recovered).astype(np.int8), {}),
        "onset_s": (dims, R(onset), {"units": "s"}),
        "onset_pct": (dims, R(onset_pct), {"units": "%"}),
        "baseline_ok": (dims, R(ctrl_ok).astype(np.int8), {}),
        "accepted_early": (dims, R(np.asarray(final.accepted)).astype(np.int8), {}),
        "decided_s": (dims, R((np.asarray(final.step).astype(np.int64) - pstart) * dt),
                      {"units": "s", "long_name": "time after the push onset at which the case ended"}),
    }
    if getattr(cases, "grid_index", None) is not None:
        data["in_shard"] = (dims, R(np.ones(n, np.int8)), {"long_name": "1: a case of this shard"})
    return data


def _steady_variables(sw, st, cases, final, coords: dict) -> dict:
    """The per-(config, walker axes, mode) variables: the steady states and their controls."""
    n = cases.n_grid
    outc = np.asarray(final.outcome)
    sdims = ("config",) + tuple(a.key for a in sw.axes) + ("mode",)
    sshape = tuple(len(coords[d]) for d in sdims)
    return {
        "cycle_s": (sdims, st.cycle_s.reshape(sshape), {"units": "s", "long_name": "steady cycle of the mode"}),
        "cycle_change_pct": (sdims, st.change_pct.reshape(sshape), {"units": "%"}),
        "steady_converged": (sdims, np.asarray(st.converged).reshape(sshape).astype(np.int8), {}),
        "steady_strides_s": (sdims + ("stride",), st.strides_s.reshape(sshape + (-1,)), {"units": "s"}),
        "control_survived": (sdims, (outc[n:] == Outcome.WALKING).reshape(sshape).astype(np.int8), {}),
    }


def _run_attrs(sw, cases, final, info: dict, fp: str) -> dict:
    """The run's attributes: what ran (sweep, configs, device, dtype) and how long each part took."""
    import jax

    from mjx_walker.engine import program_store
    spec, dt, n = sw.spec, sw.dt, cases.n_grid
    run_s = float(info.get("run_s", np.nan))
    steps_c = int(info.get("steps_computed", 0))
    decided = float(info.get("steps_decided", 0)) * dt
    device = jax.local_devices()[0]
    return {
        "title": spec.title or "push-robustness sweep", "fingerprint": fp, "sweep_toml": sw.source,
        "config_paths": json.dumps([str(p) for p in sw.config_paths]),
        "device": str(device), "device_kind": getattr(device, "device_kind", ""),
        "n_devices": len(info.get("devices", [])), "dtype": str(np.asarray(final.qpos).dtype), "dt_s": dt,
        "horizon_s": spec.horizon_s, "cases": int(n), "controls": int(len(np.asarray(final.outcome)) - n),
        "wall_s": float(info.get("sweep_wall_s", np.nan)), "rollout_wall_s": float(info.get("rollout_wall_s", np.nan)),
        "run_s": run_s, "compile_s": float(info.get("compile_s", np.nan)), "steady_wall_s": float(info.get("steady_wall_s", np.nan)),
        "steady_compile_s": float(info.get("steady_compile_s", np.nan)),
        "compile_work_s": float(info.get("compile_work_s", np.nan)), "precompile": int(spec.engine.precompile),
        "precompile_misses": int(info.get("precompile_misses", 0)),
        "steady_precompile_misses": int(info.get("steady_precompile_misses", 0)),
        # host phases of the sweep's wall: before the steady states (with engine.precompile: their batch
        # built and their program lowered too; steady_compile_s is then only the wait for its compile),
        # the steady-state call (run, analysed, saved), building the sweep's batch
        **{k: float(info.get(k, np.nan)) for k in ("prepare_s", "steady_call_s", "cases_s")},
        "steps_computed": steps_c, "steps_per_s": steps_c / run_s if run_s > 0 else np.nan,
        "case_s_decided_per_wall_s": decided / float(info.get("rollout_wall_s", np.nan)),
        "batch_sizes": json.dumps(sorted(set(info.get("batch_sizes", [])), reverse=True)),
        "batch_per_chunk": json.dumps(info.get("batch_sizes", [])), "chunk_run_s": json.dumps(info.get("chunk_run_s", [])),
        "active_per_chunk": json.dumps(info.get("active_per_chunk", [])),
        "timeline": json.dumps(info.get("timeline", {})),
        # the time the calling thread spent lowering programs compiled ahead (compile work on the
        # critical path that no wait counts: with engine.precompile, the steady states' first program)
        "prepare_compile_s": float(info.get("prepare_compile_s", 0.0)),
        "resumed_at_chunk": int(info.get("resumed_at_chunk", 0)), "transfer_s": float(info.get("transfer_s", 0.0)),
        "accept_on_orbit": int(spec.engine.accept_on_orbit), "steps_decided": int(info.get("steps_decided", 0)),
        "peak_device_bytes": float(info["peak_bytes"]) if info.get("peak_bytes") is not None else np.nan,
        # programs read from / written to the program store (engine.program_store), and not storable
        **{f"programs_{k}": int(info.get("program_store", {}).get(k, 0)) for k in program_store.COUNTS},
    }


def contents(sw, st, cases, final, info: dict, fp: str) -> dict:
    """What the results Dataset of a finished sweep holds, as plain data (numpy arrays, lists, numbers,
    strings; no xarray): ``data`` (name: (dims, values, attrs)), ``coords`` and ``attrs``. A shard's cases
    (``cases.grid_index``) fill their places of the grid and ``in_shard``. :func:`dataset` makes the
    Dataset of it (in this process or in the writer process, ``io.writer``)."""
    spec = sw.spec
    coords = {"config": sw.config_names(), "mode": list(spec.modes), "timing_pct": list(spec.timing_pct),
              "magnitude_N": list(spec.magnitude_N), "contact": np.arange(TALLY_CONTACTS)}
    for a in sw.axes + sw.push_axes:
        coords[a.key] = list(a.values)
    data = _case_variables(sw, st, cases, final)
    data.update(_steady_variables(sw, st, cases, final, coords))
    attrs = dict(_versions())
    attrs.update(_run_attrs(sw, cases, final, info, fp))
    for i, d in enumerate(sw.config_dicts):
        attrs[f"config_toml_{i}"] = config_mod.dumps_toml(d)
    return {"data": data, "coords": coords, "attrs": attrs}


def dataset(c: dict):
    """The ``xarray.Dataset`` of :func:`contents`' ``c``."""
    xr = _xr()
    ds = xr.Dataset({k: xr.Variable(d, v, attrs=a) for k, (d, v, a) in c["data"].items()}, coords=c["coords"])
    ds.attrs.update(c["attrs"])
    return ds


def _nc3_safe(attrs: dict) -> dict:
    """netCDF3 stores 32-bit integers only: a count beyond them (case-steps of a large sweep) is kept as a
    float64, exact up to 2^53, rather than failing the write of a finished run."""
    out = {}
    for k, v in attrs.items():
        if isinstance(v, (bool, np.bool_)):
            out[k] = int(v)
        elif isinstance(v, (int, np.integer)) and not -2**31 <= int(v) < 2**31:
            out[k] = float(v)
        else:
            out[k] = v
    return out


def save(ds, path: str | Path) -> None:
    """Write a Dataset as netCDF (scipy backend, no extra dependency), atomically."""
    ds = ds.copy()
    ds.attrs = _nc3_safe(ds.attrs)
    atomic_write(Path(path), lambda tmp: ds.to_netcdf(tmp, engine="scipy"))


def open_results(path: str | Path):
    """A sweep's results (``results.nc`` or its folder) as an ``xarray.Dataset`` (loaded into memory)."""
    xr = _xr()
    p = Path(path)
    if p.is_dir():
        p = p / "results.nc"
    if not p.is_file():
        raise ConfigError(f"no results file at {p} (run `mjx-walker sweep` first)")
    try:
        with xr.open_dataset(p, engine="scipy") as ds:
            return ds.load()
    except Exception as exc:  # a truncated or foreign file
        raise ConfigError(f"{p}: not a readable results file ({type(exc).__name__}: {exc})") from None


STEADY_FIELDS = ("cycle_s", "change_pct", "strides_s", "converged", "walking", "outcome", "hc_step")


def save_steady(path: Path, st, sw, fp: str) -> None:
    """The steady states of a sweep (``steady.npz``): the restartable states (``state.*``) and their
    cycle measurements (also in ``results.nc``), with the inputs' fingerprint."""
    from mjx_walker.model.state import to_arrays

    arrays = {"state." + k: np.asarray(v) for k, v in to_arrays(st.state).items()}
    for j, o in enumerate(st.orbit_state):
        arrays.update({f"orbit{j}." + k: np.asarray(v) for k, v in to_arrays(o).items()})
    arrays.update({k: np.asarray(getattr(st, k)) for k in STEADY_FIELDS})

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, fingerprint=np.asarray(fp), wall_s=np.asarray(st.wall_s), modes=np.asarray(list(sw.spec.modes)),
                     orbit_lag=np.asarray(st.orbit_lag), **arrays)
    atomic_write(path, write)


def load_steady(path: Path, fp: str):
    """The steady states saved by :func:`save_steady` (None if missing, unreadable or of other inputs)."""
    from mjx_walker.engine import steady as steady_mod
    from mjx_walker.model.state import from_arrays

    try:
        z = dict(np.load(path, allow_pickle=False))
        if str(z["fingerprint"]) != fp:
            return None
        state = from_arrays({k[len("state."):]: v for k, v in z.items() if k.startswith("state.")})
        orbit = tuple(from_arrays({k[len(f"orbit{j}."):]: v for k, v in z.items() if k.startswith(f"orbit{j}.")})
                      for j in range(3))
        return steady_mod.Steady(state=state, wall_s=float(z["wall_s"]), info={}, orbit_state=orbit,
                                 orbit_lag=int(z["orbit_lag"]),
                                 **{k: z[k].astype(bool) if k in ("converged", "walking") else z[k]
                                    for k in STEADY_FIELDS})
    except (OSError, KeyError, ValueError, ConfigError):
        return None


# ------------------------------------------------------------------------------------------------
# boundaries.csv
# ------------------------------------------------------------------------------------------------

def write_boundaries(ds, path: str | Path) -> list[dict]:
    rows = boundaries(ds)
    cols = [d for d in ds["outcome"].dims if d != "magnitude_N"]
    cols = cols + [c for c in BOUNDARY_COLUMNS if c not in cols]

    def write(tmp):
        with open(tmp, "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=cols)
            wr.writeheader()
            for r in rows:
                wr.writerow({k: (f"{v:g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write(Path(path), write)
    return rows


def compare(a, b) -> dict:
    """How two results of the same grid differ (e.g. float32 vs float64, early acceptance vs the full
    horizon, two GPUs): outcome codes, survival flips (and how many sit next to a limit: a neighbour
    along magnitude has another survival in either run), and limits that moved."""
    if a["outcome"].shape != b["outcome"].shape:
        raise ConfigError(f"the results have different grids: {dict(a['outcome'].sizes)} vs {dict(b['outcome'].sizes)}")
    A, B = a["outcome"].values, b["outcome"].values
    sa, sb = A == Outcome.WALKING, B == Outcome.WALKING
    near = np.zeros_like(sa)
    for s in (sa, sb):
        d = s[..., 1:] != s[..., :-1]
        near[..., 1:] |= d
        near[..., :-1] |= d
    flip = sa != sb
    ra, rb = boundaries(a), boundaries(b)
    moved = [dict({k: v for k, v in x.items() if k not in ("lower_N", "upper_N")},
                  lower_N=[x["lower_N"], y["lower_N"]], upper_N=[x["upper_N"], y["upper_N"]])
             for x, y in zip(ra, rb) if (x["lower_N"], x["upper_N"]) != (y["lower_N"], y["upper_N"])]
    step = float(np.min(np.diff(a["magnitude_N"].values))) if a.sizes["magnitude_N"] > 1 else np.nan
    out = {"cases": int(A.size), "outcome_codes_differ": int((A != B).sum()), "survival_flips": int(flip.sum()),
           "flips_next_to_a_limit": int((flip & near).sum()), "flips_elsewhere": int((flip & ~near).sum()),
           "limits": len(ra), "limits_moved": len(moved),
           "largest_move_N": float(max((max(abs(m["lower_N"][0] - m["lower_N"][1]), abs(m["upper_N"][0] - m["upper_N"][1]))
                                        for m in moved), default=0.0)), "grid_step_N": step, "moved": moved}
    if "accepted_early" in b and int(b["accepted_early"].sum()):
        acc = b["accepted_early"].values == 1
        out["accepted_early"] = int(acc.sum())
        out["accepted_but_failed_in_a"] = int((acc & ~sa).sum())
    return out
