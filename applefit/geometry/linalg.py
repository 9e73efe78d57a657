"""Solves and inverses of the small dense systems in the fits' inner loops (3x3, 4x4).

The circle, sphere and colour fits solve a 3x3 or 4x4 system a few times per apple. At that
size numpy.linalg's per-call work (argument checks, error-state handling, gufunc dispatch)
costs several times the arithmetic; LAPACK's ``gesv`` through SciPy's thin wrapper is the same
LU factorisation with partial pivoting that numpy runs, without it. Both raise
``numpy.linalg.LinAlgError`` on a singular matrix, so callers keep numpy's contract.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@functools.cache
def _gesv() -> Callable[..., Any]:
    # Imported on first use: scipy.linalg takes a while to load, which `applefit --help` should not wait for.
    from scipy.linalg.lapack import dgesv

    return dgesv  # type: ignore[no-any-return]


def solve(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """x with ``a @ x = b`` for one square ``a`` (n, n) and ``b`` (n,) or (n, k), like :func:`numpy.linalg.solve`."""
    _, _, x, info = _gesv()(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    if info > 0:
        raise np.linalg.LinAlgError("Singular matrix")
    if info < 0:
        raise ValueError(f"illegal value in argument {-info} of LAPACK dgesv")
    out: FloatArray = x
    return out


def inv(a: ArrayLike) -> FloatArray:
    """The inverse of one square matrix, like :func:`numpy.linalg.inv`."""
    m = np.asarray(a, dtype=np.float64)
    return solve(m, np.eye(m.shape[0]))
