"""mjx-walker: a GPU-batched neuromusculoskeletal walking simulator and perturbation-sweep engine
(Aoi, Ogihara, Sugimoto & Tsuchiya 2008, phase resetting based on foot-contact information).

Python API (the CLI is a thin layer over it)::

    from mjx_walker import load_config, load_sweep, run_sweep, open_results, boundaries
    sw = load_sweep("smoke")                  # a shipped sweep, or a path to one
    ds = run_sweep(sw, "runs/smoke")          # an xarray.Dataset over (config, mode, timing_pct, magnitude_N)
    rows = boundaries(ds)                     # the Fig. 5 limits
"""

__version__ = "0.4.4"

from .config import ConfigError, load_config  # noqa: E402


def load_sweep(path, overrides=()):
    """Load and validate a sweep file (see :func:`mjx_walker.sweep.load`)."""
    from . import sweep

    return sweep.load(path, overrides)


def run_sweep(sw, out_dir, resume: bool = False, progress_bar: bool = True):
    """Run a loaded sweep into ``out_dir`` and return its results (see :func:`mjx_walker.sweep.run`)."""
    from . import sweep

    return sweep.run(sw, out_dir, resume=resume, progress_bar=progress_bar)


def open_results(path):
    """A finished sweep's results as an ``xarray.Dataset`` (see :mod:`mjx_walker.results`)."""
    from . import results

    return results.open_results(path)


def boundaries(ds):
    """The Fig. 5 limits of a results Dataset (see :func:`mjx_walker.results.boundaries`)."""
    from . import results

    return results.boundaries(ds)


__all__ = ["ConfigError", "load_config", "load_sweep", "run_sweep", "open_results", "boundaries", "__version__"]
