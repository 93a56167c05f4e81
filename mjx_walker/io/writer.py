"""A sweep's results written by a second process: ``results.nc``, ``boundaries.csv`` and ``fig5.png``.

Writing needs xarray (with pandas) and matplotlib. Imported by the sweep's own process they cost it a
second or more of the host's time (0.5 s and 0.8 s on an H200 host), and a thread does not hide them:
the import holds the interpreter lock, so the sweep's host work beside it (batches, transfers, each
chunk's bookkeeping) slows by about as much. A writer process imports them on another core while the
sweep runs; the sweep hands it the results' contents (``results.contents``: numpy arrays, coordinates,
attributes) when it has them, and waits for the files.

:class:`Writer` starts the process (``python -m mjx_walker.io.writer``, on the CPU: it never touches a
GPU); :meth:`Writer.write` sends one job and returns what each part took. If the process failed to
start, died or reports an error, the files are written in the calling process instead (a warning says
why): finished results are never lost to the writer.
"""

from __future__ import annotations

import glob
import json
import os
import pickle
import selectors
import subprocess
import tempfile
import sys
import time
import warnings
from pathlib import Path

READY = b"ready "
READY_TIMEOUT_S = 300.0
"""How long :meth:`Writer.write` waits for the process's imports (a hung process is then given up)."""
WRITE_TIMEOUT_S = 3600.0
"""How long it waits for the files once the job is sent (then the process is given up, the files written here)."""


GPU_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin")


def likely_gpu() -> bool:
    """Whether jax will probably run on a GPU here (one of its GPU plugins is installed and
    ``JAX_PLATFORMS`` does not leave it out), known without importing jax: where a command starts the
    writer process at its own start, beside its imports and the device's start-up. A wrong guess costs
    only a process started for nothing (or started later, by the sweep)."""
    import importlib.util

    platforms = os.environ.get("JAX_PLATFORMS", "").lower()
    if platforms and not any(k in platforms for k in ("cuda", "gpu", "rocm")):
        return False
    return any(importlib.util.find_spec(name) is not None for name in GPU_PLUGINS)


def started_if_gpu():
    """A :class:`Writer` started now where jax will probably run on a GPU (:func:`likely_gpu`), else None:
    what a command starts at its own start, beside its imports, for a sweep to write its files with."""
    return Writer() if likely_gpu() else None


def save_files(ds, out: Path, name: str, derived: bool) -> dict:
    """The results Dataset ``ds`` saved as ``out/name``, and with ``derived`` the files drawn from it
    (``plots.write_derived``). Returns the seconds each took (``save``, ``boundaries``, ``plot``)."""
    from mjx_walker.io import plots, results

    t0 = time.perf_counter()
    results.save(ds, out / name)
    t1 = time.perf_counter()
    more = plots.write_derived(ds, out) if derived else {"boundaries": 0.0, "plot": 0.0}
    return {"save": t1 - t0, **more}


def write_files(contents: dict, out: Path, name: str, derived: bool) -> tuple[object, dict]:
    """The results Dataset of ``contents`` (``results.dataset``), and its files (:func:`save_files`).
    Returns ``(ds, seconds)`` (``build``, ``save``, ``boundaries``, ``plot``)."""
    from mjx_walker.io import results

    t0 = time.perf_counter()
    ds = results.dataset(contents)
    return ds, {"build": time.perf_counter() - t0, **save_files(ds, out, name, derived)}


def _remove_leftovers(out: Path, names: list[str], since: float) -> None:
    """The temporary files a writer killed while writing left in ``out``: ``outputs.atomic_write``'s
    ``NAME*.tmp`` of the files it writes (``names``), made since ``since`` (time.time()). The process is
    gone, so none of them is still being written; another's temporary files are left alone."""
    for name in names:
        for f in out.glob(f"{glob.escape(name)}*.tmp") if out.is_dir() else ():
            try:
                if f.stat().st_mtime >= since - 1.0:
                    f.unlink()
            except OSError:
                pass


class Writer:
    """The writer process, started now; :meth:`write` once, or :meth:`close` (a context manager closes it).
    A command may start it at its own start (:func:`likely_gpu`) and hand it to ``sweep.run``."""

    def __init__(self, command: list[str] | None = None):
        """``command``: the process to start (default: this module's :func:`_main`, the same Python)."""
        self.started = time.time()
        self.ready_at = None
        # this package, not whatever the working directory holds (python -m puts it first on the path)
        root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1", PYTHONSAFEPATH="1",
                   PYTHONPATH=os.pathsep.join([root] + [q for q in [os.environ.get("PYTHONPATH")] if q]))
        self.err = tempfile.TemporaryFile()  # (a pipe nobody reads could fill and block the process)
        try:
            self.proc = subprocess.Popen(command or [sys.executable, "-m", "mjx_walker.io.writer"], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=self.err, env=env)
        except OSError as e:
            self.proc, self.why = None, f"{type(e).__name__}: {e}"

    def write(self, contents: dict, out: Path, name: str, derived: bool) -> dict:
        """Write the run's files (see :func:`write_files`) in the writer process, waiting for them; returns
        the seconds each part took, ``wait`` (for the writer's imports) and ``where`` ("process" or, when
        the process failed, "inline": written here after a warning)."""
        t0 = time.perf_counter()
        why = getattr(self, "why", None)
        if self.proc is not None:
            try:
                line = self._line(READY_TIMEOUT_S)  # its imports done
                if not line.startswith(READY):
                    raise RuntimeError("the writer process did not start")
                self.ready_at = float(line[len(READY):])  # (time.time() when its imports were done)
                t_ready = time.perf_counter()
                job = {"contents": contents, "out": str(Path(out).resolve()), "name": name, "derived": derived}
                pickle.dump(job, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                self.proc.stdin.close()
                reply = self._line(WRITE_TIMEOUT_S)
                rc = self.proc.wait(timeout=60)
                if rc != 0 or not reply:
                    raise RuntimeError(f"exit status {rc}")
                return dict(json.loads(reply), wait=t_ready - t0, where="process")
            except Exception as e:  # noqa: BLE001 - the files are written here instead
                err = self._stderr()
                why = f"{type(e).__name__}: {e}" + (f"; its stderr: {err}" if err else "")
                self.close()
                from mjx_walker.io import plots  # (written here next: its import is needed anyway)

                _remove_leftovers(Path(out), [name] + (list(plots.DERIVED_FILES) if derived else []), self.started)
        _, seconds = write_files(contents, out, name, derived)  # (first the files, then the warning)
        warnings.warn(f"the results' writer process failed ({why}); the files were written in this process",
                      RuntimeWarning, stacklevel=2)
        return dict(seconds, wait=time.perf_counter() - t0 - sum(seconds.values()), where="inline")

    def _line(self, timeout_s: float) -> bytes:
        """The process's next line on stdout, or b"" if none came within ``timeout_s``."""
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            return self.proc.stdout.readline() if sel.select(timeout_s) else b""

    def _stderr(self) -> str:
        try:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait(timeout=5)
            self.err.seek(0)
            return self.err.read().decode(errors="replace")[-2000:].strip()
        except Exception:  # noqa: BLE001
            return ""

    def close(self) -> None:
        """Stop the process if it still runs (a sweep that ended without writing)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for f in (getattr(self.proc, "stdin", None), getattr(self.proc, "stdout", None), self.err):
            try:
                if f is not None:
                    f.close()
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _warm_up() -> None:
    """Make, save and draw something small: the first Dataset built and saved in a process pays for
    xarray's and pandas' lazy imports and caches (0.3 s and 0.1 s of a fig5's writing), which the writer
    pays while the sweep still runs."""
    import io

    import matplotlib.pyplot as plt
    import numpy as np

    from mjx_walker.io import results

    c = {"data": {"a": (("config", "mode"), np.zeros((1, 2), np.int8), {"units": "s"}),
                  "b": (("config", "mode", "contact"), np.full((1, 2, 3), np.nan), {})},
         "coords": {"config": ["warm-up"], "mode": ["none", "both"], "contact": np.arange(3)},
         "attrs": {"title": "warm-up", "cases": 2, "wall_s": 0.5}}
    results.dataset(c).to_netcdf(engine="scipy")  # (in memory: bytes, as results.save writes a file)
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [0, 1])
    ax.set_title("warm-up", y=1.0)
    fig.savefig(io.BytesIO(), format="png", dpi=50)
    plt.close(fig)


def _main() -> int:
    """The writer process: import, warm up, say ready, read one pickled job from stdin, write, reply with
    timings. It never imports jax (nothing it writes needs it), so it starts in about a second."""
    import matplotlib

    matplotlib.use("Agg")
    from mjx_walker.io import plots, results  # noqa: F401 - imported before the job comes

    _warm_up()

    reply = sys.stdout.buffer
    sys.stdout = sys.stderr  # (anything printed while writing must not mix with the reply)
    reply.write(READY + f"{time.time()!r}\n".encode())
    reply.flush()
    job = pickle.load(sys.stdin.buffer)
    _, seconds = write_files(job["contents"], Path(job["out"]), job["name"], job["derived"])
    reply.write(json.dumps(seconds).encode() + b"\n")
    reply.flush()
    # The files are written and closed: exit without the interpreter's teardown (a tenth of a second or more
    # of unloading modules, which the sweep would wait for).
    os._exit(0)


if __name__ == "__main__":
    raise SystemExit(_main())
