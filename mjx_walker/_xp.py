"""The array namespace of the equation modules: ``jax.numpy`` for JAX arrays and tracers (the jitted
step), ``numpy`` for host arrays (the MuJoCo C baseline, analysis). One implementation of each
equation serves both."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def namespace(*xs):
    """``jnp`` if any argument is a JAX array (or tracer), else ``np``."""
    return jnp if any(isinstance(x, jax.Array) for x in xs) else np
