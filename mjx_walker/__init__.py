"""mjx-walker: a GPU-batched neuromusculoskeletal walking simulator and perturbation-sweep engine
(Aoi, Ogihara, Sugimoto & Tsuchiya 2008, phase resetting based on foot-contact information).

Python API (the CLI is a thin layer over it)::

    from mjx_walker import load_config, load_sweep, run_sweep, open_results, boundaries
    sw = load_sweep("smoke")                  # a shipped sweep, or a path to one
    ds = run_sweep(sw, "runs/smoke")          # an xarray.Dataset over (config, mode, timing_pct, magnitude_N)
    rows = boundaries(ds)                     # the Fig. 5 limits
"""

__version__ = "0.8.0"

import importlib
import importlib.abc
import importlib.util
import sys

from mjx_walker.config import ConfigError, load_config  # noqa: E402

# Where each module of the flat layout (versions up to 0.4) now lives: ``from mjx_walker import sweep``
# keeps working (resolved on first use, so importing the package stays cheap). ``analysis``, ``config``
# and ``engine`` are packages now that re-export what those modules held.
_MOVED = {
    "schema": "config.schema", "outputs": "config.outputs",
    **{m: f"model.{m}" for m in ("body", "muscles", "contact", "oscillators", "controller", "reference",
                                  "planar", "delays", "state", "walker", "push", "outcome", "step", "linalg")},
    "steady": "engine.steady", "progress": "engine.progress",
    "results": "io.results", "plots": "io.plots", "findings": "io.findings",
    **{m: f"experiments.{m}" for m in ("walk", "sweep", "response", "calibrate", "bench", "baseline")},
    "boundary": "experiments.bisect",
}


def __getattr__(name: str):
    if name in _MOVED:
        return importlib.import_module(f"mjx_walker.{_MOVED[name]}")
    raise AttributeError(f"module 'mjx_walker' has no attribute '{name}'")


class _OldModuleNames(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """``import mjx_walker.sweep`` / ``from mjx_walker.step import step`` (the flat layout's paths) give
    the module where it lives now (the same module object, not a copy)."""

    def find_spec(self, fullname, path=None, target=None):
        head, _, old = fullname.partition(".")
        if head == "mjx_walker" and old in _MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        module = importlib.import_module(f"mjx_walker.{_MOVED[spec.name.partition('.')[2]]}")
        self._spec = module.__spec__  # the import system sets __spec__ on it; put its own back
        return module

    def exec_module(self, module):
        module.__spec__ = self._spec


if not any(isinstance(f, _OldModuleNames) for f in sys.meta_path):
    sys.meta_path.append(_OldModuleNames())


def load_sweep(path, overrides=()):
    """Load and validate a sweep file (see :func:`mjx_walker.sweep.load`)."""
    from mjx_walker.experiments import sweep

    return sweep.load(path, overrides)


def run_sweep(sw, out_dir, resume: bool = False, progress_bar: bool = True):
    """Run a loaded sweep into ``out_dir`` and return its results (see :func:`mjx_walker.sweep.run`)."""
    from mjx_walker.experiments import sweep

    return sweep.run(sw, out_dir, resume=resume, progress_bar=progress_bar)


def open_results(path):
    """A finished sweep's results as an ``xarray.Dataset`` (see :mod:`mjx_walker.results`)."""
    from mjx_walker.io import results

    return results.open_results(path)


def boundaries(ds):
    """The Fig. 5 limits of a results Dataset (see :func:`mjx_walker.results.boundaries`)."""
    from mjx_walker.io import results

    return results.boundaries(ds)


__all__ = ["ConfigError", "load_config", "load_sweep", "run_sweep", "open_results", "boundaries", "__version__"]
