"""The small-system solves give numpy.linalg's answers exactly and keep its error contract."""

from __future__ import annotations

import numpy as np
import pytest

from applefit.geometry import linalg


@pytest.mark.parametrize("n", [3, 4])
def test_solve_and_inv_match_numpy_to_the_bit(n: int) -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        a = rng.normal(size=(n, n))
        a = a @ a.T + 1e-3 * np.eye(n)  # the normal equations the fits solve
        b = rng.normal(size=n)
        assert np.array_equal(linalg.solve(a, b), np.linalg.solve(a, b))
        assert np.array_equal(linalg.inv(a), np.linalg.inv(a))
    x = linalg.solve(a, b)
    assert np.allclose(a @ x, b)


def test_a_singular_matrix_raises_numpys_error() -> None:
    a = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]])
    with pytest.raises(np.linalg.LinAlgError):
        linalg.solve(a, np.ones(3))
    with pytest.raises(np.linalg.LinAlgError):
        linalg.inv(np.zeros((4, 4)))
