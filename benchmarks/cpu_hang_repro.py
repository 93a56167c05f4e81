"""Minimal reproducer of the CPU hang (jaxlib 0.10.2, 2 cores): a loop whose body has two independent
batched Cholesky factorizations, as MJX's dense mass-matrix path has (fwd_position and the Euler step).

    python benchmarks/cpu_hang_repro.py 1024 2000     # hangs: both intra-op threads wait in ParallelBatchMap
    python benchmarks/cpu_hang_repro.py 256 2000      # finishes

jaxlib's batched LAPACK kernels split the batch over XLA's intra-op pool and block until the pieces are
done; when the thunk executor runs the two factorizations at once on a 2-thread pool, both threads block
on work queued behind them. --xla_cpu_multi_thread_eigen=false does not help. mjx-walker avoids LAPACK
altogether (sim.jacobian = "sparse": MJX's pure-JAX factorisation) and, if a program still has LAPACK
calls, runs CPU batches in blocks of 256 (mjx_walker/engine.py). A script, not a test: it can hang.
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
B, steps = int(sys.argv[1]), int(sys.argv[2])
rng = np.random.default_rng(0)
A = rng.normal(size=(B, 9, 9))
M = A @ A.transpose(0, 2, 1) + 9 * np.eye(9)


def body(i, x):
    m1 = x + jnp.sin(x) * 1e-3  # elementwise work before each factorization
    m2 = x + jnp.cos(x) * 1e-3 + jnp.eye(9)
    l1, l2 = jnp.linalg.cholesky(m1), jnp.linalg.cholesky(m2)
    return 0.5 * (l1 @ jnp.swapaxes(l1, 1, 2) + l2 @ jnp.swapaxes(l2, 1, 2)) - 0.5 * jnp.eye(9)


f = jax.jit(lambda x: jax.lax.fori_loop(0, steps, body, x))
jax.block_until_ready(f(jnp.asarray(M)))
print("finished", B, steps, flush=True)
