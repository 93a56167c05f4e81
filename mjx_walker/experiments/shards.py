"""A sweep over several hosts: independent shards (``mjx-walker sweep --shard K/N``), their merge
(``mjx-walker merge DIR``), and one job of N processes joined by ``jax.distributed``
(``--coordinator HOST:PORT --num-processes N --process-id K``).

Shard K of N (:func:`mjx_walker.experiments.sweep.shard_cases`) walks every steady state (each shard
computes the same ones), every unpushed control and the pushed cases whose flat grid index is K
modulo N, into ``DIR/shard-K-of-N/`` (``steady.npz``, ``checkpoint.npz`` while it runs: ``--resume``
continues it; ``shard.nc`` when done: the grid's arrays with its own cases filled in, ``in_shard``).
:func:`merge` joins the N ``shard.nc`` into ``DIR/results.nc`` (plus ``boundaries.csv``, ``fig5.png``,
``steady.npz``): every per-case array as one unsharded run writes it.

A job of N processes (:func:`run_distributed`): after ``jax.distributed.initialize``, process K runs
shard K on its own local devices; the processes tell each other through the distributed runtime's
key-value store when their shard has finished (or failed), process 0 merges, and no process ends
before the merge has (a process that left early would fail JAX's shutdown barrier for all of them).
All processes must see the same ``DIR`` (a shared file system).
"""

from __future__ import annotations

import json
import re
import shutil
import time
from pathlib import Path

import numpy as np

from mjx_walker.config import outputs
from mjx_walker.config.walker_config import ConfigError
from mjx_walker.experiments import sweep as sweep_mod

SHARD_DIR = re.compile(r"^shard-(\d+)-of-(\d+)$")
SUMMED = ("cases", "steps_computed", "steps_decided", "precompile_misses", "steady_precompile_misses", "n_devices",
          "steps_per_s", "case_s_decided_per_wall_s")
"""Attributes of the merged run that add up over the shards (counts; rates of shards run side by side)."""
LONGEST = ("wall_s", "rollout_wall_s", "run_s", "compile_s", "steady_wall_s", "steady_compile_s", "compile_work_s",
           "prepare_s", "steady_call_s", "cases_s", "prepare_compile_s", "transfer_s", "resumed_at_chunk",
           "peak_device_bytes")
"""Attributes of the merged run that are the largest shard's (times, as if the shards ran side by side)."""
PER_SHARD = ("batch_per_chunk", "chunk_run_s", "active_per_chunk", "timeline")
"""JSON attributes kept as a list with one entry per shard."""
SHARD_ONLY = ("shard", "shard_index", "shard_count", "sweep_fingerprint")


class ShardFailed(RuntimeError):
    """Another process of a ``jax.distributed`` job failed (its message says how)."""


# ------------------------------------------------------------------------------------------------
# merge
# ------------------------------------------------------------------------------------------------

def find(out_dir: str | Path) -> tuple[int, list[Path]]:
    """The shard count N and the N ``shard.nc`` files of ``DIR/shard-K-of-N/``; a clear error for a
    folder without shards, shards of different N, and missing or unfinished shards."""
    d = Path(out_dir)
    if not d.is_dir():
        raise ConfigError(f"merge {d}: not a folder")
    found = {}
    for q in d.iterdir():
        m = SHARD_DIR.match(q.name)
        if m and q.is_dir():
            found[q.name] = (int(m.group(1)), int(m.group(2)))
    if not found:
        raise ConfigError(f"merge {d}: no shard folders (shard-K-of-N) there; run `mjx-walker sweep SWEEP --out {d} "
                          "--shard K/N` for K = 0 .. N-1 first")
    ns = sorted({n for _, n in found.values()})
    if len(ns) > 1:
        raise ConfigError(f"merge {d}: shards of different shard counts N ({', '.join(map(str, ns))}: "
                          f"{', '.join(sorted(found))}); keep the shards of one N there")
    n = ns[0]
    files = [sweep_mod.shard_folder(d, (k, n)) / sweep_mod.SHARD_FILE for k in range(n)]
    missing = [f"shard-{k}-of-{n}" + (" (unfinished: run it again with --resume)" if f.parent.is_dir() else "")
               for k, f in enumerate(files) if not f.is_file()]
    if missing:
        raise ConfigError(f"merge {d}: {len(missing)} of {n} shards missing or unfinished: {', '.join(missing)}")
    return n, files


def _check_same_sweep(d: Path, shards: list) -> str:
    """The sweep fingerprint the shards share (or a clear error naming the first that differs)."""
    fp0 = shards[0].attrs.get("sweep_fingerprint")
    for k, ds in enumerate(shards):
        fp, n = ds.attrs.get("sweep_fingerprint"), len(shards)
        if fp is None or ds.attrs.get("shard") != f"{k}/{n}":
            raise ConfigError(f"merge {d}: shard-{k}-of-{n}/{sweep_mod.SHARD_FILE} is not shard {k}/{n} of a sweep")
        if fp != fp0:
            raise ConfigError(f"merge {d}: shard-{k}-of-{n} and shard-0-of-{n} are shards of different sweeps (their "
                              "fingerprints differ: sweep file, --set, configs, package version, precision, backend "
                              "or local device count); rerun the odd ones")
    return fp0


def _join_arrays(d: Path, shards: list, log) -> dict:
    """Per variable, the merged values: a per-case variable from the shard that ran each case, a
    per-(walker, mode) one (steady states, controls: every shard has them) from shard 0."""
    masks = [ds["in_shard"].values.astype(bool) for ds in shards]
    counts = np.sum(masks, axis=0)
    if (counts != 1).any():
        raise ConfigError(f"merge {d}: the shards do not cover the grid once ({int((counts == 0).sum())} cases in no "
                          f"shard, {int((counts > 1).sum())} in several)")
    grid_dims = shards[0]["in_shard"].dims
    out = {}
    for v in shards[0].data_vars:
        if v == "in_shard":
            continue
        x = shards[0][v]
        if x.dims[:len(grid_dims)] == grid_dims:
            vals = x.values.copy()
            for m, ds in zip(masks, shards):
                m = m.reshape(m.shape + (1,) * (x.ndim - m.ndim))
                vals = np.where(m, ds[v].values, vals)
        else:
            vals = x.values
            differ = [k for k, ds in enumerate(shards) if not np.array_equal(ds[v].values, vals, equal_nan=True)]
            if differ:
                log(f"WARNING: {v} of shard(s) {differ} differs from shard 0's (their steady states were computed on "
                    "other hardware?); results.nc keeps shard 0's")
        out[v] = vals
    return out


def _json_union(values) -> str:
    return json.dumps(sorted({b for v in values for b in json.loads(v)}, reverse=True))


def merged_attrs(attrs: list[dict], fp: str) -> dict:
    """The merged run's attributes: shard 0's, with counts summed (:data:`SUMMED`), times the longest
    shard's (:data:`LONGEST`), per-chunk lists one per shard (:data:`PER_SHARD`), the sweep's fingerprint."""
    out = {k: v for k, v in attrs[0].items() if k not in SHARD_ONLY}
    for k in SUMMED:
        if k in out:
            out[k] = type(out[k])(np.nansum([a[k] for a in attrs]))
    for k in LONGEST:
        if k in out:
            vals = [float(a[k]) for a in attrs]
            out[k] = type(out[k])(np.nan if np.isnan(vals).all() else np.nanmax(vals))
    for k in PER_SHARD:
        if k in out:
            out[k] = json.dumps([json.loads(a[k]) for a in attrs])
    if "batch_sizes" in out:
        out["batch_sizes"] = _json_union(a["batch_sizes"] for a in attrs)
    devices = sorted({str(a.get("device", "")) for a in attrs})
    out["device"] = devices[0] if len(devices) == 1 else "; ".join(devices)
    out.update(fingerprint=fp, shards=len(attrs))
    return out


def _check_target(d: Path, fp: str) -> None:
    """``DIR`` may receive the merged run: it holds no other sweep's results or run."""
    res = d / "results.nc"
    if res.is_file():
        from mjx_walker.io import results

        if results.open_results(res).attrs.get("fingerprint") != fp:
            raise ConfigError(f"merge {d}: its results.nc was made by another sweep than its shards; move it away")
    marker = d / "fingerprint"
    if marker.is_file() and marker.read_text().strip() != fp:
        raise ConfigError(f"merge {d}: it holds another sweep's run (its fingerprint file differs from the shards'); "
                          "merge the shards in a folder of their own")


def merge(out_dir: str | Path, log=None):
    """Join ``DIR/shard-K-of-N/shard.nc`` (K = 0 .. N-1) into ``DIR/results.nc``, ``boundaries.csv``,
    ``fig5.png`` (and ``steady.npz``, ``sweep.toml``, ``fingerprint``), as one unsharded run writes them;
    returns the results Dataset. Merging again gives the same files."""
    from mjx_walker.io import plots, results

    log = log or (lambda msg: None)
    d = Path(out_dir)
    n, files = find(d)
    shards = [results.open_results(f) for f in files]
    fp = _check_same_sweep(d, shards)
    _check_target(d, fp)
    arrays = _join_arrays(d, shards, log)
    ds = shards[0].drop_vars("in_shard")
    for v, vals in arrays.items():
        ds[v] = ds[v].copy(data=vals)
    ds.attrs = merged_attrs([s.attrs for s in shards], fp)
    outputs.prepare_dir(d)
    results.save(ds, d / "results.nc")
    (d / "sweep.toml").write_text(ds.attrs["sweep_toml"])
    (d / "fingerprint").write_text(fp + "\n")
    steady = files[0].parent / "steady.npz"
    if steady.is_file():
        shutil.copyfile(steady, d / "steady.npz")
    plots.write_derived(ds, d)
    log(f"merged {n} shard(s): {int(ds.attrs['cases'])} cases")
    return ds


# ------------------------------------------------------------------------------------------------
# one job over several processes (jax.distributed)
# ------------------------------------------------------------------------------------------------

POLL_MS = 2000
"""Each wait on the key-value store lasts this long, so that Ctrl-C is seen between them."""


def _client():
    from jax._src import distributed

    c = distributed.global_state.client
    if c is None:
        raise ConfigError("the distributed runtime is not started (jax.distributed.initialize: --coordinator)")
    return c


def _get(client, key: str, timeout_s: float | None) -> str:
    """The value of ``key`` once some process has set it (waiting up to ``timeout_s``; None: no limit)."""
    t_end = None if timeout_s is None else time.monotonic() + timeout_s
    while True:
        try:
            return client.blocking_key_value_get(key, POLL_MS)
        except Exception as exc:  # noqa: BLE001 (jax raises its runtime error type on a deadline)
            if "DEADLINE_EXCEEDED" not in str(exc):
                raise
        if t_end is not None and time.monotonic() > t_end:
            raise ShardFailed(f"waited {timeout_s:g} s for {key} of the distributed job: no process set it")


def _status(exc: BaseException | None) -> str:
    if exc is None:
        return "ok"
    kind = ("config" if isinstance(exc, ConfigError) else
            "interrupted" if isinstance(exc, KeyboardInterrupt) else "error")
    return f"{kind}: {str(exc) or type(exc).__name__}"


def _raise(status: str, who: str) -> None:
    """Raise the failure a status names (nothing for ``ok``)."""
    if status == "ok":
        return
    kind, _, msg = status.partition(": ")
    msg = f"{who}: {msg}"
    raise (ConfigError(msg) if kind == "config" else KeyboardInterrupt(msg) if kind == "interrupted"
           else ShardFailed(msg))


def _same_sweep(client, k: int, n: int, fp: str, timeout_s: float) -> None:
    """Every process runs the same sweep (same fingerprint), checked before anything is simulated."""
    client.key_value_set(f"mjx-walker/fingerprint/{k}", fp)
    other = [j for j in range(n) if _get(client, f"mjx-walker/fingerprint/{j}", timeout_s) != fp]
    if other:
        raise ConfigError(f"--process-id {k}: process(es) {other} run another sweep (fingerprints differ: sweep file, "
                          "--set, configs, package version, precision, backend or local device count); start every "
                          "process with the same command and the same number of local devices")


def run_distributed(sw, out_dir: str | Path, process_id: int, num_processes: int, resume: bool = False,
                    progress_bar: bool = True, log=None, timeout_s: float | None = None):
    """Process ``process_id`` of a ``jax.distributed`` job (initialized already) runs shard
    ``process_id`` of ``num_processes`` of ``sw`` on its local devices; process 0 then merges every
    shard into ``out_dir/results.nc``. Every process returns the merged results (or raises the
    failure of the first process that failed: :class:`ShardFailed` for an error, ``ConfigError``,
    ``KeyboardInterrupt``). ``timeout_s``: the longest wait for the other processes (None: none; a
    process that dies is noticed by the runtime's heartbeats, which end every process)."""
    from mjx_walker.io import results

    log = log or (lambda msg: None)
    k, n = process_id, num_processes
    client = _client()
    sweep_mod.check_shard(sw, (k, n))
    _same_sweep(client, k, n, sweep_mod.fingerprint(sw), 300.0)
    err = None
    try:
        sweep_mod.run(sw, out_dir, resume=resume, progress_bar=progress_bar, log=log, shard=(k, n), dataset=False)
    except (Exception, KeyboardInterrupt) as exc:  # told to the others, then raised here
        err = exc
    client.key_value_set(f"mjx-walker/shard/{k}", _status(err))
    if n > 1:
        log(f"process {k}: shard {k} of {n} {'done' if err is None else 'failed'}; waiting for the other processes")
    if k == 0:
        end = next((f"{s.partition(': ')[0]}: process {j}: {s.partition(': ')[2]}"
                    for j in range(n) for s in [_get(client, f"mjx-walker/shard/{j}", timeout_s)] if s != "ok"), "ok")
        if end == "ok":
            try:
                merge(out_dir, log)
            except (Exception, KeyboardInterrupt) as exc:
                end = _status(exc)
        client.key_value_set("mjx-walker/end", end)
    else:
        end = _get(client, "mjx-walker/end", timeout_s)
    if err is not None:
        raise err
    _raise(end, "the distributed sweep")
    return results.open_results(Path(out_dir) / "results.nc")
