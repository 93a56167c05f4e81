"""Progress of long rollouts: a tqdm bar of simulated work with cases ended, sim-s per wall-s and ETA.

The bar counts case-steps: a case that ended (fell, or reached its horizon) counts as all its steps
done, so the ETA stays honest when most cases end early.
"""

from __future__ import annotations

import sys
import time

from tqdm import tqdm


class Bar:
    """``engine.rollout(progress=Bar(label))``: one line, updated after every chunk (stderr)."""

    def __init__(self, label: str, enabled: bool = True, stream=None):
        self.label = label
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self._bar = None
        self._t0 = time.perf_counter()
        self._last = 0

    def __call__(self, info: dict) -> None:
        if not self.enabled:
            return
        dt = info["dt"]
        total_s = info["steps_total"] * dt
        if self._bar is None:
            self._bar = tqdm(total=round(total_s, 3), unit="case-s", desc=self.label, file=self.stream,
                             dynamic_ncols=True, mininterval=0.5, smoothing=0.1,
                             bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} case-s "
                                        "[{elapsed}<{remaining}] {postfix}")
            self._t0 = time.perf_counter()
        done_s = info["steps_done"] * dt
        wall = max(time.perf_counter() - self._t0, 1e-9)
        self._bar.set_postfix_str(f"cases ended {info['ended']}/{info['cases']}, {done_s / wall:,.0f} sim-s/wall-s, "
                                  f"batch {info['batch']}", refresh=False)
        self._bar.update(round(done_s - self._last, 3))
        self._last = done_s

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
