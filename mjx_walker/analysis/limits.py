"""The Fig. 5 stability limits of a results Dataset: pure numpy on its outcome arrays (and the pushes
a boundary search tried beside the grid, ``probe_magnitude_N`` / ``probe_outcome``).

A limit is the largest push of one direction survived contiguously from zero (paper Sec. 4.2, Fig. 5).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_walker.model.codes import Outcome

DIRECTIONS = ("backward", "forward")


def key_dims(ds) -> list[str]:
    """The dimensions of one limit: every case dimension but ``magnitude_N``."""
    return [d for d in ds["outcome"].dims if d != "magnitude_N"]


@dataclasses.dataclass(frozen=True)
class Tried:
    """Every push tried (the grid's and the search's), the limit's axes first: ``outcome`` (..., magnitude),
    ``probe_magnitude`` / ``probe_outcome`` (..., direction, probe) or None without a search."""

    magnitudes: np.ndarray
    outcome: np.ndarray
    probe_magnitude: np.ndarray | None
    probe_outcome: np.ndarray | None

    @classmethod
    def of(cls, ds) -> "Tried":
        dims = key_dims(ds)
        probes = "probe_magnitude_N" in ds
        pt = lambda v: ds[v].transpose(*dims, "direction", "probe").values if probes else None
        return cls(np.asarray(ds["magnitude_N"].values, float), ds["outcome"].transpose(*dims, "magnitude_N").values,
                   pt("probe_magnitude_N"), pt("probe_outcome"))

    def at(self, idx: tuple, sign: int) -> tuple[np.ndarray, np.ndarray]:
        """The magnitudes of one direction tried at the limit ``idx`` and their outcomes."""
        mags, oc = self.magnitudes, self.outcome[idx]
        if self.probe_magnitude is not None:
            d = DIRECTIONS.index("forward" if sign > 0 else "backward")
            pm, po = self.probe_magnitude[idx][d], self.probe_outcome[idx][d]
            keep = np.isfinite(pm)
            mags, oc = np.concatenate([mags, pm[keep]]), np.concatenate([oc, po[keep]])
        side = mags > 0 if sign > 0 else mags < 0
        return mags[side], oc[side]


def _limit(mags: np.ndarray, outcome: np.ndarray, sign: int) -> dict:
    """The largest push of one direction survived contiguously from the smallest one (see boundaries)."""
    side = mags > 0 if sign > 0 else mags < 0
    order = np.argsort(np.abs(mags[side]))
    m, o = mags[side][order], outcome[side][order]
    if m.size == 0:
        return {"limit": np.nan, "fail": np.nan, "contiguous": True, "bracketed": False}
    failed = o != Outcome.WALKING
    broke = int(np.argmax(failed)) if failed.any() else None  # the first push not survived
    # the last survived before it (0 if even the smallest failed), or the largest tried if none failed
    limit = float(m[-1]) if broke is None else (float(m[broke - 1]) if broke > 0 else 0.0)
    contiguous = broke is None or not np.any(o[broke:] == Outcome.WALKING)
    bracketed = broke is not None and o[-1] in (Outcome.FELL, Outcome.STALLED)
    return {"limit": limit, "fail": float(m[broke]) if broke is not None else np.nan,
            "contiguous": bool(contiguous), "bracketed": bool(bracketed)}


def boundaries(ds) -> list[dict]:
    """Per (config, axes, mode, timing): ``lower_N`` / ``upper_N``, the largest backward / forward push
    survived, contiguous with zero (0 if even the smallest failed); ``lower_fail_N`` / ``upper_fail_N``,
    the next larger push tried, which did not survive (NaN: none did), so the limit lies between the two.
    With the boundary search (``method = "bisect"``) the pushes it tried count beside the grid's.
    ``*_contiguous``: no larger push of that direction survived after the first failure. ``*_bracketed``:
    the largest push tried failed (fell or stalled), so the limit lies inside the grid. An unstable case
    ends the contiguous run (it is no survival) and is counted in ``n_unstable`` (grid cases).
    ``baseline_ok`` 0: the unpushed walker itself failed."""
    other = key_dims(ds)
    tried = Tried.of(ds)
    oc = tried.outcome
    ok = ds["baseline_ok"].transpose(*other, "magnitude_N").values
    coords = {d: ds[d].values for d in other}  # once: a Dataset lookup per limit cost more than the limit
    rows = []
    for idx in np.ndindex(*oc.shape[:-1]):
        o = oc[idx]
        row = {d: coords[d][i].item() if hasattr(coords[d][i], "item") else coords[d][i] for d, i in zip(other, idx)}
        lo, up = _limit(*tried.at(idx, -1), -1), _limit(*tried.at(idx, +1), +1)
        row.update(lower_N=lo["limit"], upper_N=up["limit"], lower_fail_N=lo["fail"], upper_fail_N=up["fail"],
                   lower_contiguous=lo["contiguous"],
                   upper_contiguous=up["contiguous"], lower_bracketed=lo["bracketed"], upper_bracketed=up["bracketed"],
                   n_unstable=int(np.sum(o == Outcome.UNSTABLE)), n_stalled=int(np.sum(o == Outcome.STALLED)),
                   baseline_ok=bool(np.all(ok[idx])))
        rows.append(row)
    return rows
