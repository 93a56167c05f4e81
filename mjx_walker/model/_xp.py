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


def fold(op, x, axis: int = -1):
    """``op``-reduce ``x`` over a small static ``axis`` as a chain of element-wise operations on static
    slices (np or jnp). Under ``vmap`` on a GPU a reduction over a few elements is a kernel of its own;
    the chain fuses with its neighbours (issue 8: kernels per step). Summation runs in index order."""
    axis = axis % x.ndim
    pick = lambda i: x[(slice(None),) * axis + (i,)]
    out = pick(0)
    for i in range(1, x.shape[axis]):
        out = op(out, pick(i))
    return out


def usum(x, axis: int = -1):
    """Sum over a small static axis (``fold`` with +)."""
    return fold(lambda a, b: a + b, x, axis)


def umax(x, axis: int = -1):
    """Maximum over a small static axis (``fold``)."""
    return fold(namespace(x).maximum, x, axis)


def uall(x, axis: int = -1):
    """Logical and over a small static axis (``fold``)."""
    return fold(lambda a, b: a & b, x, axis)


def uany(x, axis: int = -1):
    """Logical or over a small static axis (``fold``)."""
    return fold(lambda a, b: a | b, x, axis)
