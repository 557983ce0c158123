"""Min-norm control allocation v = G^T (G G^T)^{-1} w (eqs. psudo1, psudo2).

The 6x6 Gram matrix is factored by an unrolled Cholesky (pure jnp, no LAPACK call), after
scaling by 1/k_f so that float32 keeps its precision (G's entries are of order k_f)."""
import jax.numpy as jnp


def _cholesky(A, n):
    """Lower-triangular L with L L^T = A, unrolled for a static n (lists of scalars)."""
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = A[j, j] - sum(L[j][k] ** 2 for k in range(j))
        L[j][j] = jnp.sqrt(d)
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    return L


def _cho_solve(L, B, n):
    """Solve L L^T X = B for X, B (n, m), by forward and back substitution."""
    y = [None] * n
    for i in range(n):
        y[i] = (B[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x)


def pinv_rows(G, scale=None):
    """G^+ = G^T (G G^T)^{-1} for a full-row-rank G (r, m), r <= m, via the unrolled Cholesky.

    ``scale`` (e.g. k_f) divides G before the factorization and G^+ after it."""
    s = jnp.max(jnp.abs(G)) if scale is None else scale
    A = G / s
    r = A.shape[0]
    L = _cholesky(A @ A.T, r)
    X = _cho_solve(L, A, r)  # (G G^T)^{-1} G, scaled
    return X.T / s


def min_norm_solve(G, w, scale=None):
    """The minimum-norm v with G v = w."""
    return pinv_rows(G, scale) @ w
