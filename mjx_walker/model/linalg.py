"""Small dense linear algebra in plain JAX operations (no LAPACK call).

jaxlib 0.10's batched LAPACK kernels deadlock on a 2-core CPU for large batches (README, engine), and
cuSOLVER's batched factorizations are slow for 9 x 9 systems; an unrolled Cholesky of a 9 x 9 matrix is a
few dozen fused element-wise operations per case under ``vmap``.
"""

from __future__ import annotations

import jax.numpy as jnp


def cho_solve_small(a, b):
    """Solve A x = b for one symmetric positive-definite (n, n) A and (n,) b, n small (unrolled).

    Cholesky A = L L^T column by column, then forward and back substitution.
    """
    n = a.shape[-1]
    cols, inv = [], []  # columns of L, 1 / L_jj (one division per column: divisions and square roots
    for j in range(n):  # are the costly element-wise operations that break fusions)
        s = a[:, j]
        for k in range(j):
            s = s - cols[k] * cols[k][j]
        r = 1.0 / jnp.sqrt(s[j])
        cols.append(jnp.where(jnp.arange(n) >= j, s * r, 0.0))
        inv.append(r)
    y = []
    for i in range(n):  # L y = b
        acc = b[i]
        for k in range(i):
            acc = acc - cols[k][i] * y[k]
        y.append(acc * inv[i])
    x = [None] * n
    for i in reversed(range(n)):  # L^T x = y
        acc = y[i]
        for k in range(i + 1, n):
            acc = acc - cols[i][k] * x[k]
        x[i] = acc * inv[i]
    return jnp.stack(x)
