"""Shared fixtures for the mjx_walker tests.

float64 is switched on at import so every test (and every jitted function) runs in double precision
unless it asks otherwise; the default config is read from the repository's ``configs/default.toml``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

# One XLA compilation cache for the whole test session (subprocesses inherit it): identical programs
# (the same walker chunk in several tests and CLI runs) compile once.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="mjx-walker-xla-cache-"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

from mjx_walker.config import walker_config as config
from mjx_walker.model import walker  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO / "configs" / "default.toml"
SUBSTITUTE_CONFIG = REPO / "configs" / "substitute_gains.toml"
"""The physics tests run on the substitute parameter set with the paper's ankle gains: a fixed
reference that the calibration (which moves ``default.toml``) does not change."""


@pytest.fixture(scope="session")
def default_config_path() -> Path:
    return DEFAULT_CONFIG


@pytest.fixture(scope="session")
def cfg() -> config.WalkerConfig:
    """The validated substitute config (frozen, so safe to share)."""
    return config.load_config(SUBSTITUTE_CONFIG)


@pytest.fixture(scope="session")
def w(cfg) -> walker.Walker:
    """The free (floating-base) walker built from the substitute config."""
    return walker.make_walker(cfg)


@pytest.fixture(scope="session")
def params(cfg):
    """Default numeric parameters (float64, reset mode 'none')."""
    return walker.params_from_config(cfg)
