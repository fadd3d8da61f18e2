"""The experiments of a physical fit as one least-squares problem.

The fit minimises ``S(x) = sum_i r_i^2``, ``r_i = (f_model,i(x) - f_i) / s_i`` over all
points of all experiments (``s_i`` the ``sd``; 1 without one) within box bounds, by
:func:`scipy.optimize.least_squares` (:meth:`GlobalModel.solve`, which also fits the
others with some parameters held fixed, for the profiles of
:mod:`markovmix.fitting.intervals`). The Jacobian is by central differences,
``dr/dx_i = (r(x + h_i e_i) - r(x - h_i e_i)) / (2 h_i)``, one-sided of second order at
the box, in one batched evaluation per experiment (:meth:`GlobalModel.jacobian`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from markovmix.fitting.experiments import Experiment

#: Relative finite-difference steps: the chain is smooth to rounding; the ODE solver's
#: tolerance (:data:`~markovmix.fitting.experiments.ODE_RTOL`) sets the continuum model's
#: noise floor.
FD_REL = {"chain": 1e-6, "continuous": 1e-4}


class GlobalModel:
    """The experiments of a global fit: stacked weighted residuals and their Jacobian."""

    def __init__(self, experiments: Sequence[Experiment], lo: np.ndarray, hi: np.ndarray) -> None:
        self.experiments = list(experiments)
        self.lo, self.hi = lo, hi
        self.fraction = np.concatenate([e.fraction for e in experiments])
        self.weights = np.concatenate([e.weights for e in experiments])
        self.h_rel = FD_REL[experiments[0].model]

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Model values at every experiment's points, stacked, ``(B, n)``."""
        X = np.atleast_2d(X)
        return np.concatenate([e.predict(X) for e in self.experiments], axis=1)

    def residuals_batch(self, X: np.ndarray) -> np.ndarray:
        """``r_i = (f_model,i - f_i) / s_i`` for a batch of parameter vectors, ``(B, n)``."""
        return (self.predict(X) - self.fraction) * self.weights

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """The residuals ``r (n,)`` at one parameter vector."""
        return self.residuals_batch(np.asarray(x)[None])[0]

    def ss(self, x: np.ndarray) -> float:
        """The sum of squares ``S(x) = sum_i r_i^2``."""
        r = self.residuals(x)
        return float(r @ r)

    def jacobian(self, x: np.ndarray, cols: Sequence[int] | None = None) -> np.ndarray:
        """``dr/dx[cols]``: central differences with ``h_i = h_rel max(|x_i|, 1e-3 span_i)``,
        one-sided (second order) where ``x +- h`` would leave the box; one batched
        evaluation for all columns."""
        x = np.asarray(x, dtype=float)
        cols = list(range(x.size)) if cols is None else list(cols)
        span = self.hi - self.lo
        X = [x]
        plan = []
        for i in cols:
            h = self.h_rel * max(abs(x[i]), 1e-3 * span[i])
            if x[i] + h > self.hi[i]:
                s = -1
            elif x[i] - h < self.lo[i]:
                s = 1
            else:
                s = 0
            a, b = x.copy(), x.copy()
            if s == 0:
                a[i] += h
                b[i] -= h
            else:
                a[i] += s * h
                b[i] += 2 * s * h
            X += [a, b]
            plan.append((s, h))
        R = self.residuals_batch(np.array(X))
        J = np.empty((R.shape[1], len(cols)))
        for c, (s, h) in enumerate(plan):
            ra, rb = R[1 + 2 * c], R[2 + 2 * c]
            J[:, c] = (ra - rb) / (2 * h) if s == 0 else (-3 * R[0] + 4 * ra - rb) / (2 * s * h)
        return J

    def solve(
        self, x0: np.ndarray, fixed: Mapping[int, float] | None = None, max_nfev: int | None = None
    ) -> tuple[np.ndarray, Any]:
        """Least squares over the parameters not in ``fixed`` (index -> value), from ``x0``."""
        fixed = dict(fixed or {})
        x0 = np.clip(np.asarray(x0, dtype=float), self.lo, self.hi)
        for i, v in fixed.items():
            x0[i] = v
        free = [i for i in range(x0.size) if i not in fixed]
        if not free:
            return x0, None

        def full(y: np.ndarray) -> np.ndarray:
            x = x0.copy()
            x[free] = y
            return x

        lo, hi = self.lo[free], self.hi[free]
        scale = np.maximum(np.abs(x0[free]), 1e-3 * (hi - lo))
        sol = least_squares(
            lambda y: self.residuals(full(y)),
            x0[free],
            jac=lambda y: self.jacobian(full(y), free),
            bounds=(lo, hi),
            method="trf",
            x_scale=scale,
            ftol=1e-12,
            xtol=1e-10,
            gtol=1e-12,
            max_nfev=max_nfev,
        )
        return full(np.clip(sol.x, lo, hi)), sol
