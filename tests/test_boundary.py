"""The boundary search (``method = "bisect"``): bracket logic on made-up outcomes, then whole runs of a
tiny sweep (its probes are the grid cases at those magnitudes; an interrupted search resumes to the
same results)."""

from __future__ import annotations

import numpy as np
import pytest

from mjx_walker.experiments import bisect as boundary
from mjx_walker.io import results
from mjx_walker.experiments import sweep
from mjx_walker.config.walker_config import ConfigError
from mjx_walker.model.state import Outcome

W, F, U, S = Outcome.WALKING, Outcome.FELL, Outcome.UNSTABLE, Outcome.STALLED
MAGS = [-15.0, -10.0, -5.0, 5.0, 10.0, 15.0]
SPEC = boundary.BisectSpec(rounds=2, points=4, tolerance_N=1.0)


def _ds(outcomes, ok=1):
    import xarray as xr

    o = np.asarray(outcomes, np.int8)[None, None, None, :]
    dims = ("config", "mode", "timing_pct", "magnitude_N")
    return xr.Dataset({"outcome": (dims, o), "baseline_ok": (dims, np.full_like(o, ok))},
                      coords={"config": ["w"], "mode": ["none"], "timing_pct": [30.0], "magnitude_N": MAGS})


def test_brackets_are_cut_into_equal_parts_and_probes_move_the_limits():
    ds = _ds([F, W, W, W, W, F])
    todo = boundary.plan(ds, SPEC)
    assert [(idx, d) for idx, d, _ in todo] == [((0, 0, 0), 0), ((0, 0, 0), 1)]
    np.testing.assert_allclose(todo[0][2], [-11, -12, -13, -14])
    np.testing.assert_allclose(todo[1][2], [11, 12, 13, 14])
    rd = {"idx": np.array([[0, 0, 0], [0, 0, 0]]), "direction": np.array([0, 1]),
          "magnitude_N": np.array([todo[0][2], todo[1][2]]),
          "outcome": np.array([[W, W, F, W], [W, F, F, F]], np.int8)}
    ds2 = boundary._add_probes(ds, [rd], SPEC)
    row, = results.boundaries(ds2)
    assert (row["lower_N"], row["lower_fail_N"], row["lower_contiguous"]) == (-12.0, -13.0, False)
    assert (row["upper_N"], row["upper_fail_N"], row["upper_contiguous"]) == (11.0, 12.0, True)
    assert boundary.plan(ds2, SPEC) == []  # both brackets are 1 N wide: done
    # without the probes the grid's own limits and brackets
    row0, = results.boundaries(ds)
    assert (row0["lower_N"], row0["lower_fail_N"], row0["upper_N"], row0["upper_fail_N"]) == (-10, -15, 10, 15)


@pytest.mark.parametrize("outcomes, ok, n", [
    ([W, W, W, W, W, W], 1, 0),  # every push survived: no bracket to refine
    ([F, W, W, W, W, F], 0, 0),  # the unpushed walker failed: limits are meaningless
    ([F, F, W, W, W, W], 1, 1),  # backward: bracket (-5, -10); forward unbracketed
    ([F, U, W, W, S, F], 1, 2),  # an unstable or stalled case ends a bracket like a fall
])
def test_only_bracketed_limits_of_good_baselines_are_refined(outcomes, ok, n):
    assert len(boundary.plan(_ds(outcomes, ok), SPEC)) == n


def test_a_limit_at_zero_is_bracketed_from_zero():
    (_, d, m), = boundary.plan(_ds([W, W, W, F, W, W]), SPEC)  # forward: even 5 N failed
    assert d == 1
    np.testing.assert_allclose(m, [1, 2, 3, 4])


TINY = """
title = "bisect test"
config = "default"
modes = ["both"]
timing_pct = [50]
magnitude_N = [-240, -120, 0, 120, 240]
duration_s = 0.1
horizon_s = 2.0
method = "bisect"
[bisect]
rounds = 2
points = 3
tolerance_N = 2.0
[steady]
settle_s = 2.0
after_switch_s = 3.0
strides = 2
tolerance_pct = 5.0
[overrides]
"outcome.stall_window_s" = 1.0
"outcome.stall_min_progress_m" = 0.5
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("bisect")
    (d / "b.toml").write_text(TINY)
    sw = sweep.load(d / "b.toml")
    return sw, d, sweep.run(sw, d / "run", progress_bar=False)


def test_bisect_narrows_every_bracketed_limit_inside_the_grids_bracket(tiny):
    sw, _, ds = tiny
    grid = {k: results.boundaries(ds.drop_vars(["probe_magnitude_N", "probe_outcome"]))[0][k]
            for k in ("lower_N", "lower_fail_N", "upper_N", "upper_fail_N")}
    row, = results.boundaries(ds)
    assert ds.attrs["method"] == "bisect" and ds.attrs["bisect_rounds"] >= 1
    assert (ds["probe_outcome"] >= 0).sum() == ds.attrs["bisect_cases"] > 0
    for side in ("lower", "upper"):
        lo, fail = row[f"{side}_N"], row[f"{side}_fail_N"]
        if not np.isfinite(grid[f"{side}_fail_N"]):
            continue
        # the refined bracket lies inside the grid's and is 120 / 4^2 = 7.5 N wide (or the search stopped early)
        assert abs(grid[f"{side}_N"]) <= abs(lo) < abs(fail) <= abs(grid[f"{side}_fail_N"])
        assert abs(fail - lo) <= 120 / 4 ** ds.attrs["bisect_rounds"] + 1e-9


@pytest.mark.slow
def test_probes_are_the_grid_cases_at_those_magnitudes(tiny):
    """A grid sweep over the first round's pushes gives the probes' outcomes (same start, timing, horizon)."""
    sw, d, ds = tiny
    pm = ds["probe_magnitude_N"].values.reshape(2, -1)[:, :3]
    po = ds["probe_outcome"].values.reshape(2, -1)[:, :3]
    mags = sorted(float(m) for m in pm[np.isfinite(pm)])
    assert mags
    text = TINY.replace('method = "bisect"', "").replace("magnitude_N = [-240, -120, 0, 120, 240]",
                                                         f"magnitude_N = {mags}")
    (d / "g.toml").write_text(text)
    g = sweep.run(sweep.load(d / "g.toml"), d / "grid", progress_bar=False)
    got = dict(zip(g["magnitude_N"].values.tolist(), g["outcome"].values.reshape(-1).tolist()))
    want = {float(m): int(o) for m, o in zip(pm[np.isfinite(pm)], po[np.isfinite(pm)])}
    assert got == want


@pytest.mark.slow
def test_an_interrupted_search_resumes_to_the_same_results(tiny, monkeypatch):
    sw, d, ds = tiny
    real = boundary._run_round
    calls = []

    def stop_in_round_2(*a, **k):
        calls.append(a[10])  # the round number
        if a[10] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(boundary, "_run_round", stop_in_round_2)
    out = d / "resume"
    with pytest.raises(KeyboardInterrupt):
        sweep.run(sw, out, progress_bar=False)
    assert (out / "grid.nc").is_file() and (out / "round-1.npz").is_file() and not (out / "results.nc").exists()
    monkeypatch.setattr(boundary, "_run_round", real)
    msgs = []
    ds2 = sweep.run(sw, out, resume=True, progress_bar=False, log=msgs.append)
    assert not any(m.startswith("bisect round 1") for m in msgs) and any(m.startswith("bisect round 2") for m in msgs)
    assert not (out / "grid.nc").exists() and not list(out.glob("round-*.npz"))  # results.nc holds them
    for v in ("outcome", "probe_magnitude_N", "probe_outcome"):
        np.testing.assert_array_equal(ds2[v].values, ds[v].values, err_msg=v)


@pytest.mark.parametrize("edit, fragment", [
    (lambda t: t.replace('method = "bisect"', 'method = "bisection"'), "method = 'bisection'"),
    (lambda t: t.replace("points = 3", "points = 0"), "bisect.points = 0"),
    (lambda t: t.replace("tolerance_N = 2.0", "tolerance_N = 0"), "bisect.tolerance_N = 0"),
    (lambda t: t.replace("rounds = 2", "round = 2"), "did you mean 'rounds'"),
])
def test_bad_bisect_tables_are_rejected(tmp_path, edit, fragment):
    p = tmp_path / "b.toml"
    p.write_text(edit(TINY))
    with pytest.raises(ConfigError) as exc:
        sweep.load(p)
    assert fragment in str(exc.value)
