"""Bayesian optimisation: a Gaussian process (tinygp) and expected improvement.

What is run on real lasers and accelerators (e.g. Xopt's ``BayesianGenerator``):
a GP surrogate of x over the normalised knobs, Matern-5/2 kernel with one
length scale per knob (automatic relevance determination), fitted by
maximising the marginal likelihood, and the next shot where the expected
improvement over the best value seen (margin ``xi`` = 0.01 in standardised
units) is largest.

- GP: tinygp (maintained, pure JAX: its ``GaussianProcess`` is built and
  conditioned inside the jitted shot loop). The data live in a fixed-size
  buffer of the run's shots; the GP sees at most ``gp_size`` = 64 of them
  (all of them until then, afterwards the 32 best and the 32 most recent), so
  every shot costs the same whatever the budget; unused buffer rows get a
  noise variance of 1e6, which takes them out of the fit. Targets are
  standardised (mean, std over the GP's points); observation noise variance
  ``noise`` (1e-3 of the standardised variance: the model is deterministic,
  this is jitter for the float32 Cholesky).
- Hyper-parameters: the three length scales, by maximum marginal likelihood
  (tinygp's ``log_probability``), as a hill climb warm-started from the
  previous shot: after every shot each log length scale may move by
  ``fit_step`` = 0.15, to the best of the 7 neighbours; kept in [0.02, 2],
  starting at 0.2.
- Acquisition: EI on 3 x ``n_candidates`` random candidates per shot
  (uniform in the cube, and Gaussian around the incumbent with standard
  deviations 0.05 and 0.01), the best one shot next; no initial design.
- Safe variant (a proximal, trust-region BO as in Xopt's
  ``max_travel_distances``): the same candidates confined to the box of
  half-width 0.1 around the last shot, so every proposal is reachable in one
  shot.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from temporl_jax.baselines.core import SAFE_LIMIT, Method

_LOG_LS_MIN, _LOG_LS_MAX = math.log(0.02), math.log(2.0)


class State(NamedTuple):
    X: jax.Array  # (B, 3) every shot's point (rows >= n unused)
    Y: jax.Array  # (B,) its value
    n: jax.Array  # int32: shots so far
    log_ls: jax.Array  # (3,) log length scales
    best_x: jax.Array
    best_v: jax.Array


def _gp(log_ls, X, diag):
    import tinygp

    # L2: tinygp's stationary kernels default to the L1 distance, with which a
    # Matern kernel is not positive definite in more than one dimension.
    kernel = tinygp.kernels.Matern52(distance=tinygp.kernels.distance.L2Distance())
    return tinygp.GaussianProcess(kernel, X / jnp.exp(log_ls), diag=diag)


def _predict(log_ls, X, ys, diag, X_test):
    """Posterior mean and variance at ``X_test`` (the diagonal only: tinygp's
    ``condition`` builds the full test covariance, C^2 N for C candidates)."""
    gp = _gp(log_ls, X, diag)
    scaled = X_test / jnp.exp(log_ls)
    eye = jnp.eye(X.shape[0], dtype=X.dtype)
    l_inv = gp.solver.solve_triangular(eye)  # L^-1 once, then matrix products (faster than a wide solve)
    A = l_inv @ gp.kernel(gp.X, scaled)  # L^-1 K(X, X*)
    mean = A.T @ (l_inv @ ys)
    return mean, 1.0 - jnp.sum(A * A, axis=0)  # Matern-5/2 of unit amplitude: k(x, x) = 1


def _subset(state: State, gp_size: int):
    """Indices and mask of the points the GP sees (the best and the most recent)."""
    B = state.Y.shape[0]
    n = state.n
    if B <= gp_size:
        idx = jnp.arange(B)
        return idx, idx < n
    h = gp_size // 2
    ar = jnp.arange(B)
    _, top = jax.lax.top_k(jnp.where(ar < n, state.Y, -jnp.inf), h)
    recent = n - (gp_size - h) + jnp.arange(gp_size - h)
    dup = jnp.any(recent[:, None] == top[None, :], axis=1)
    full = n > gp_size
    idx = jnp.where(full, jnp.concatenate([top, recent]), jnp.arange(gp_size))
    mask = jnp.where(full, jnp.concatenate([jnp.ones((h,), bool), ~dup]), jnp.arange(gp_size) < n)
    return jnp.clip(idx, 0, B - 1), mask


def _data(state: State, gp_size: int, noise: float):
    idx, mask = _subset(state, gp_size)
    X, y = state.X[idx], state.Y[idx]
    cnt = jnp.maximum(jnp.sum(mask), 1)
    mu = jnp.sum(jnp.where(mask, y, 0.0)) / cnt
    sd = jnp.sqrt(jnp.sum(jnp.where(mask, (y - mu) ** 2, 0.0)) / cnt)
    sd = jnp.maximum(sd, 1e-3)
    ys = jnp.where(mask, (y - mu) / sd, 0.0)
    diag = jnp.where(mask, noise, 1e6).astype(X.dtype)
    return X, ys, diag, mask


def make(budget: int, safe: bool, *, gp_size: int = 64, n_candidates: int = 128, noise: float = 1e-3,
         xi: float = 0.01, fit_rounds: int = 1, fit_step: float = 0.15, init_length_scale: float = 0.2) -> Method:

    # Hill-climb the marginal likelihood in the log length scales: every shot
    # compares the current scales with a step of +-fit_step on each one (forward
    # passes only, one batched Cholesky: the gradient through the Cholesky costs
    # 40x more on the CPU) and moves to the best, fit_rounds times.
    moves = jnp.concatenate([jnp.zeros((1, 3)), fit_step * jnp.eye(3), -fit_step * jnp.eye(3)])

    def fit(state: State) -> State:
        X, ys, diag, _ = _data(state, gp_size, noise)

        def body(log_ls, _):
            trial = jnp.clip(log_ls + moves.astype(log_ls.dtype), _LOG_LS_MIN, _LOG_LS_MAX)
            lp = jax.vmap(lambda l: _gp(l, X, diag).log_probability(ys))(trial)
            lp = jnp.where(jnp.isfinite(lp), lp, -jnp.inf).at[0].add(1e-6)  # ties: stay
            return trial[jnp.argmax(lp)], None

        log_ls, _ = jax.lax.scan(body, state.log_ls, None, length=fit_rounds)
        return state._replace(log_ls=log_ls)

    def init(key, x0, v0, g0):
        X = jnp.zeros((budget, 3), x0.dtype).at[0].set(x0)
        Y = jnp.zeros((budget,), x0.dtype).at[0].set(v0)
        log_ls = jnp.full((3,), math.log(init_length_scale), x0.dtype)
        return State(X, Y, jnp.int32(1), log_ls, x0, v0)

    def candidates(state, prev, key):
        k1, k2, k3 = jax.random.split(key, 3)
        if safe:
            r = SAFE_LIMIT * (1.0 - 1e-4)  # strictly inside the reachable box, float32 rounding included
            lo, hi = jnp.maximum(prev - r, 0.0), jnp.minimum(prev + r, 1.0)
        else:
            lo, hi = jnp.zeros_like(prev), jnp.ones_like(prev)
        uni = lo + (hi - lo) * jax.random.uniform(k1, (n_candidates, 3), prev.dtype)
        near = state.best_x + 0.05 * jax.random.normal(k2, (n_candidates, 3), prev.dtype)
        close = state.best_x + 0.01 * jax.random.normal(k3, (n_candidates, 3), prev.dtype)
        return jnp.concatenate([uni, jnp.clip(near, lo, hi), jnp.clip(close, lo, hi)])

    def ask(state, prev, key):
        X, ys, diag, mask = _data(state, gp_size, noise)
        cand = candidates(state, prev, key)
        mean, var = _predict(state.log_ls, X, ys, diag, cand)
        sd = jnp.sqrt(jnp.maximum(var, 1e-12))
        best = jnp.max(jnp.where(mask, ys, -jnp.inf))
        z = (mean - best - xi) / sd
        ei = (mean - best - xi) * jax.scipy.stats.norm.cdf(z) + sd * jax.scipy.stats.norm.pdf(z)
        ei = jnp.where(jnp.isfinite(ei), ei, -jnp.inf)
        return cand[jnp.argmax(ei)]

    def tell(state, point, value, grad, arrived):
        i = jnp.minimum(state.n, budget - 1)
        better = value > state.best_v
        state = state._replace(X=state.X.at[i].set(point), Y=state.Y.at[i].set(value), n=state.n + 1,
                               best_x=jnp.where(better, point, state.best_x),
                               best_v=jnp.where(better, value, state.best_v))
        return fit(state)

    return Method("bo", init, ask, tell)
