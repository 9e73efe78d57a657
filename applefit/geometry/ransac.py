"""A generic RANSAC, vectorised over hypotheses (scikit-image style models).

A model describes one primitive (sphere, plane, ...) through four methods:

* ``estimate_batch(samples)``: minimal solves for a batch of samples, (H, m, d) -> (params (H, P), valid (H,));
  ``valid`` also carries the model's priors (e.g. a radius range), so bad hypotheses cost no scoring;
* ``residuals_batch(params, data)``: (H, P), (N, d) -> (H, N) absolute residuals;
* ``estimate(data)``: least-squares fit on many points -> params (P,) or None;
* ``residuals(params, data)``: (N,) absolute residuals of one model.

:func:`ransac` draws hypotheses in batches, scores the whole batch with one (H x N)
residual matrix (MSAC: truncated squared residuals, which ranks hypotheses better than
an inlier count), and stops as soon as the adaptive trial count for the best inlier
ratio so far is reached. The best hypothesis is then polished by a few local
optimisation steps (least squares on its inliers, re-scored), as in LO-RANSAC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class BatchModel(Protocol):
    """What :func:`ransac` needs from a model."""

    min_samples: int

    def estimate_batch(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def residuals_batch(self, params: np.ndarray, data: np.ndarray) -> np.ndarray: ...

    def estimate(self, data: np.ndarray) -> np.ndarray | None: ...

    def residuals(self, params: np.ndarray, data: np.ndarray) -> np.ndarray: ...


@dataclass(slots=True)
class RansacResult:
    """Outcome of :func:`ransac`; ``params`` is None when no valid hypothesis was found."""

    params: np.ndarray | None
    inliers: np.ndarray
    n_trials: int
    cost: float

    @property
    def inlier_ratio(self) -> float:
        return float(self.inliers.mean()) if self.inliers.size else 0.0


def required_trials(inlier_ratio: float, min_samples: int, stop_probability: float) -> float:
    """Trials needed to draw one all-inlier sample with probability ``stop_probability``."""
    w = inlier_ratio ** min_samples
    if w <= 0.0:
        return math.inf
    if w >= 1.0:
        return 1.0
    return math.log(1.0 - stop_probability) / math.log1p(-w)


def _msac_cost(residuals: np.ndarray, threshold: float) -> np.ndarray:
    """Sum of squared residuals truncated at the threshold, over the last axis: (H, N) -> (H,), (N,) -> scalar."""
    r2 = np.minimum(residuals * residuals, threshold * threshold)
    cost: np.ndarray = r2.sum(axis=-1)
    return cost


def ransac(data: np.ndarray, model: BatchModel, *, residual_threshold: float, max_trials: int = 1000,
           stop_probability: float = 0.999, batch_size: int = 32, local_steps: int = 2,
           score_points: int | None = 256, rng: np.random.Generator | int | None = 0) -> RansacResult:
    """Robustly fit ``model`` to ``data`` (N, d); see the module docstring.

    Hypotheses are scored on a fixed random subset of ``score_points`` points (None: all):
    ranking needs far fewer points than the final inlier set, and the residual matrix is the
    dominant cost. The local optimisation and the returned inliers use all the data.
    """
    data = np.asarray(data, dtype=float)
    n = len(data)
    m = int(model.min_samples)
    rng = np.random.default_rng(rng)
    if n < m:
        return RansacResult(params=None, inliers=np.zeros(n, dtype=bool), n_trials=0, cost=math.inf)
    t = float(residual_threshold)
    score = data if score_points is None or n <= score_points else data.take(rng.integers(0, n, score_points), axis=0)
    best_cost = math.inf
    best_params: np.ndarray | None = None
    trials = 0
    needed = float(max_trials)
    while trials < min(needed, max_trials):
        b = int(min(batch_size, max_trials - trials))
        idx = rng.integers(0, n, size=(b, m))
        params, valid = model.estimate_batch(data.take(idx, axis=0))  # take: faster than data[idx]
        trials += b
        if not valid.any():
            continue
        params = params[valid]
        residuals = model.residuals_batch(params, score)
        cost = _msac_cost(residuals, t)
        j = int(np.argmin(cost))
        if cost[j] < best_cost:
            best_cost = float(cost[j])
            best_params = params[j]
            ratio = np.count_nonzero(residuals[j] < t) / len(score)
            needed = required_trials(ratio, m, stop_probability)
    if best_params is None:
        return RansacResult(params=None, inliers=np.zeros(n, dtype=bool), n_trials=trials, cost=math.inf)
    res = model.residuals(best_params, data)
    inliers = res < t
    best_cost = float(_msac_cost(res, t))  # on all the data from here on
    for _ in range(local_steps):  # LO-RANSAC: least squares on the inliers, kept only if the cost drops
        if inliers.sum() < m:
            break
        refit = model.estimate(data[inliers])
        if refit is None:
            break
        res = model.residuals(refit, data)
        refit_cost = float(_msac_cost(res, t))
        if refit_cost >= best_cost:
            break
        best_cost, best_params, inliers = refit_cost, refit, res < t
    return RansacResult(params=np.asarray(best_params, dtype=float), inliers=inliers, n_trials=trials,
                        cost=best_cost)
