"""``mujoco.mjx``, imported once without its start-up noise.

``mujoco.mjx`` prints "Failed to import warp: ..." (twice) when the optional Warp backend is not
installed; this package uses MJX's JAX backend only, so those two lines are swallowed here. Any other
output of the import is passed through.
"""

from __future__ import annotations

import contextlib
import io
import sys

_buf = io.StringIO()
with contextlib.redirect_stdout(_buf):
    from mujoco import mjx  # noqa: E402
for _line in _buf.getvalue().splitlines():
    if not (_line.startswith("Failed to import warp") or _line.startswith("Failed to import mujoco_warp")):
        print(_line, file=sys.stdout)

__all__ = ["mjx"]
