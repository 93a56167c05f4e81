"""A sweep over several hosts, on the CPU: shards (``sweep --shard K/N``) merged (``merge``) and one job
of two processes joined by ``jax.distributed`` (``--coordinator``) give the results of one run.

The sweep is the shipped smoke sweep with 6 magnitudes at one timing (12 pushed cases, 2 s horizon):
some survive, some fall, some stall. The reference is one in-process run (float64, one CPU device); the
command-line runs are float64 too (``--precision auto`` on a CPU) with one CPU device per process.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_walker.config.walker_config import ConfigError
from mjx_walker.experiments import shards, sweep
from mjx_walker.io import results

ROOT = Path(__file__).resolve().parents[1]
SETS = ["magnitude_N=[-600, -300, -150, 150, 300, 600]", "timing_pct=[30]"]
TIMEOUT_S = 600


def _env() -> dict:
    """The subprocesses' environment: CPU, one XLA device each, no proxies (jax.distributed warns they
    can hang its start), this checkout importable."""
    env = {k: v for k, v in os.environ.items() if "_proxy" not in k.lower()}
    env["XLA_FLAGS"] = re.sub(r"--xla_force_host_platform_device_count=\d+", "", env.get("XLA_FLAGS", "")).strip()
    env.update(JAX_PLATFORMS="cpu", MJX_WALKER_CPU_DEVICES="1",
               PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]))
    return env


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "mjx_walker.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=TIMEOUT_S, env=_env())


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _assert_same_results(a, b) -> None:
    """Every array of two results equal: integer ones (outcome codes, flags, counts) exactly, floating
    point ones to 1e-9 with NaN in the same places (they have come out bit-identical here)."""
    assert list(a.data_vars) == list(b.data_vars)
    assert a["outcome"].dims == b["outcome"].dims
    for v in a.data_vars:
        x, y = a[v].values, b[v].values
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9, equal_nan=True, err_msg=v)
        else:
            np.testing.assert_array_equal(x, y, err_msg=v)
    for c in a.coords:
        np.testing.assert_array_equal(a[c].values, b[c].values, err_msg=c)


@pytest.fixture(scope="module")
def tiny():
    return sweep.load("smoke", SETS)


@pytest.fixture(scope="module")
def reference(tiny, tmp_path_factory):
    """One unsharded run of the sweep, in this process."""
    out = tmp_path_factory.mktemp("reference")
    ds = sweep.run(tiny, out, progress_bar=False)
    codes = set(np.unique(ds["outcome"].values).tolist())
    assert {0, 1} <= codes, codes  # survivors and falls: the comparison means something
    return out, ds


# --------------------------------------------------------------------------------------------------
# shards and merge
# --------------------------------------------------------------------------------------------------

def _fake_cases(n_groups=3, per_group=4):
    n = n_groups * per_group
    B = n + n_groups
    return sweep.Cases(p={"row": np.arange(B)}, s={"row10": 10 * np.arange(B)}, grid_shape=(n,), n_grid=n,
                       control_of=n + np.arange(n) // per_group,
                       steady_of=np.concatenate([np.arange(n) // per_group, np.arange(n_groups)]),
                       onset_steps=np.arange(B) + 100, push_steps=np.arange(B) + 200, horizon_steps=7)


@pytest.mark.parametrize("n_shards", [1, 2, 5, 12])
def test_shards_split_the_grid_evenly_and_keep_every_control(n_shards):
    c = _fake_cases()
    parts = [sweep.shard_cases(c, (k, n_shards)) for k in range(n_shards)]
    idx = np.concatenate([p.grid_index for p in parts])
    np.testing.assert_array_equal(np.sort(idx), np.arange(c.n_grid))  # every case once
    sizes = [p.n_grid for p in parts]
    assert max(sizes) - min(sizes) <= 1
    for p in parts:
        g, n = p.grid_index, p.n_grid
        np.testing.assert_array_equal(p.p["row"][:n], g)
        np.testing.assert_array_equal(p.s["row10"][:n], 10 * g)
        np.testing.assert_array_equal(p.p["row"][n:], np.arange(c.n_grid, len(c.steady_of)))  # all controls
        np.testing.assert_array_equal(p.p["row"][p.control_of], c.control_of[g])  # each case's own control
        np.testing.assert_array_equal(p.steady_of, c.steady_of[p.p["row"]])
        np.testing.assert_array_equal(p.onset_steps, c.onset_steps[p.p["row"]])
        np.testing.assert_array_equal(p.push_steps, c.push_steps[p.p["row"]])
        assert p.horizon_steps == c.horizon_steps


@pytest.mark.slow
def test_merged_shards_equal_one_run(tiny, reference, tmp_path):
    """Two shards run one after the other (as two jobs of an array would; the first interrupted and
    resumed), then `mjx-walker merge`: the results.nc arrays, boundaries.csv and steady states of one
    unsharded run."""
    from mjx_walker import engine

    ref_dir, ref = reference
    d = tmp_path / "sharded"
    with pytest.raises(engine.RolloutInterrupted):
        sweep.run(tiny, d, progress_bar=False, shard=(0, 2), interrupt_after_chunks=1)
    assert (d / "shard-0-of-2" / "checkpoint.npz").is_file() and not (d / "shard-0-of-2" / "shard.nc").exists()
    with pytest.raises(ConfigError, match="merge .*shard-0-of-2 \\(unfinished: run it again with --resume\\)"):
        shards.merge(d)
    parts = [sweep.run(tiny, d, progress_bar=False, shard=(0, 2), resume=True),
             sweep.run(tiny, d, progress_bar=False, shard=(1, 2))]
    assert int(parts[0].attrs["resumed_at_chunk"]) == 1
    assert not (d / "shard-0-of-2" / "checkpoint.npz").exists()
    assert [int(p.attrs["cases"]) for p in parts] == [6, 6]
    assert all(int(p["in_shard"].sum()) == 6 for p in parts)
    assert not (d / "results.nc").exists() and (d / "shard-0-of-2" / "shard.nc").is_file()
    r = _cli("merge", str(d), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    merged = results.open_results(d)
    _assert_same_results(results.open_results(ref_dir), merged)
    assert merged.attrs["fingerprint"] == ref.attrs["fingerprint"]
    assert int(merged.attrs["cases"]) == 12 and int(merged.attrs["controls"]) == 2 and int(merged.attrs["shards"]) == 2
    assert float(merged.attrs["wall_s"]) == max(float(p.attrs["wall_s"]) for p in parts)
    assert "in_shard" not in merged and "shard" not in merged.attrs
    assert (d / "boundaries.csv").read_text() == (ref_dir / "boundaries.csv").read_text()
    assert (d / "fig5.png").is_file()
    assert results.load_steady(d / "steady.npz", ref.attrs["fingerprint"]) is not None
    # a finished shard is not rerun; --resume keeps it; merging again gives the same results
    with pytest.raises(ConfigError, match="--resume"):
        sweep.run(tiny, d, progress_bar=False, shard=(1, 2))
    again = sweep.run(tiny, d, resume=True, progress_bar=False, shard=(1, 2))
    assert again.attrs["wall_s"] == parts[1].attrs["wall_s"]
    _assert_same_results(merged, shards.merge(d))


@pytest.mark.slow
def test_merge_refuses_missing_foreign_and_mixed_shards(tiny, reference, tmp_path):
    """No simulation: the shards are made from the reference's own arrays."""
    _, ref = reference
    fake = lambda k, n, fp=ref.attrs["fingerprint"]: ref.assign(in_shard=ref["outcome"] * 0 + 1).assign_attrs(
        shard=f"{k}/{n}", sweep_fingerprint=fp)
    with pytest.raises(ConfigError, match="no shard folders"):
        shards.merge(tmp_path)
    d = tmp_path / "m"
    for k in (0, 2):
        (d / f"shard-{k}-of-3").mkdir(parents=True)
        results.save(fake(k, 3), d / f"shard-{k}-of-3" / "shard.nc")
    with pytest.raises(ConfigError, match=r"1 of 3 shards missing or unfinished: shard-1-of-3$"):
        shards.merge(d)
    (d / "shard-1-of-3").mkdir()
    with pytest.raises(ConfigError, match=r"shard-1-of-3 \(unfinished: run it again with --resume\)"):
        shards.merge(d)
    results.save(fake(1, 3, fp="another"), d / "shard-1-of-3" / "shard.nc")
    with pytest.raises(ConfigError, match="shards of different sweeps"):
        shards.merge(d)
    results.save(fake(1, 3), d / "shard-1-of-3" / "shard.nc")
    with pytest.raises(ConfigError, match="do not cover the grid once"):  # each claims every case
        shards.merge(d)
    (d / "shard-0-of-2").mkdir()
    with pytest.raises(ConfigError, match="different shard counts"):
        shards.merge(d)


_BAD_MULTIHOST = [
    (("--shard", "2/2"), "--shard = '2/2': N must be at least 1 and K in [0, N - 1] = [0, 1]"),
    (("--shard", "0/0"), "--shard = '0/0': N must be at least 1"),
    (("--shard", "1of2"), "--shard = '1of2': must be K/N"),
    (("--shard=-1/2",), "--shard = '-1/2': must be K/N"),
    (("--shard", "0/13"), "--shard 0/13: the sweep has 12 pushed cases, fewer than N = 13 shards; choose N in [1, 12]"),
    (("--shard", "0/2", "--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "0"),
     "--shard with --coordinator"),
    (("--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "2"),
     "--process-id = 2: must be in [0, 1] (--num-processes = 2)"),
    (("--coordinator", "127.0.0.1:1234", "--num-processes", "2"), "give --num-processes N and --process-id K"),
    (("--num-processes", "2", "--process-id", "0"), "only with --coordinator"),
    (("--coordinator", "nohostport", "--num-processes", "2", "--process-id", "0"), "must be HOST:PORT"),
    (("--set", "method=\"bisect\"", "--shard", "0/2"), "a method = \"bisect\" sweep cannot be sharded"),
]
# the fast tier runs a sample of these (each a CLI process); the slow tier runs them all
_FAST_BAD_MULTIHOST = [0, 10]


@pytest.mark.parametrize("args, fragment", [c if k in _FAST_BAD_MULTIHOST else pytest.param(*c, marks=pytest.mark.slow)
                                     for k, c in enumerate(_BAD_MULTIHOST)])
def test_bad_multihost_options_exit_2_before_simulating(tmp_path, args, fragment):
    out = tmp_path / "out"
    r = _cli("sweep", "smoke", "--out", str(out), *[a for s in SETS for a in ("--set", s)], *args, cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert fragment in r.stderr, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and not out.exists()


def test_merge_of_a_folder_without_shards_exits_2(tmp_path):
    r = _cli("merge", str(tmp_path), cwd=tmp_path)
    assert r.returncode == 2 and "no shard folders (shard-K-of-N) there" in r.stderr, r.stderr[-2000:]


# --------------------------------------------------------------------------------------------------
# two processes, one job (jax.distributed on CPU devices)
# --------------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_two_processes_joined_by_jax_distributed_write_the_results_of_one(reference, tmp_path):
    """`--coordinator 127.0.0.1:PORT --num-processes 2 --process-id K`, both started here: each runs its
    shard on its own CPU device, process 0 merges; results.nc equals the one-process run's."""
    ref_dir, _ = reference
    out = tmp_path / "job"
    port = _free_port()
    cmd = [sys.executable, "-m", "mjx_walker.cli", "sweep", "smoke", "--out", str(out), "--quiet",
           *[a for s in SETS for a in ("--set", s)], "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    # the coordinator listens on the loopback address only (JAX's default, [::]:PORT, needs IPv6)
    env = dict(_env(), JAX_COORDINATOR_BIND_ADDRESS=f"127.0.0.1:{port}")
    procs = [subprocess.Popen([*cmd, "--process-id", str(k)], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for k in (0, 1)]
    try:
        outs = [p.communicate(timeout=TIMEOUT_S) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
                p.wait(timeout=60)
    for k, (p, (so, se)) in enumerate(zip(procs, outs)):
        assert p.returncode == 0, f"process {k} exited {p.returncode}:\n{se[-3000:]}"
        assert f"wrote {out.resolve()}" in so, so
    assert "merged 2 shard(s)" in outs[0][1]
    job = results.open_results(out)
    _assert_same_results(results.open_results(ref_dir), job)
    assert int(job.attrs["shards"]) == 2 and int(job.attrs["n_devices"]) == 2
    assert len(set(job.attrs["device"].split("; "))) == 2  # each process ran on its own device
    assert (out / "boundaries.csv").read_text() == (ref_dir / "boundaries.csv").read_text()
