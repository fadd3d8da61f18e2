"""The model of a chain fit, compiled once: the states at the measured steps for a batch
of parameter sets (one march of the engine), the residuals, their Jacobian by differences
in one batched march, and the linearised covariance from it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from markovmix.arguments import Backend
from markovmix.engine.march import Observe, march
from markovmix.errors import FitError, ValidityError
from markovmix.fitting.data import Measurements
from markovmix.fitting.parameters import Parameter
from markovmix.scene.compile import compile_scene
from markovmix.scene.physical import PhysicalScene
from markovmix.scene.spec import Scene

#: Finite-difference step of the Jacobian (parameters are probabilities of order 0.1).
FD_STEP = 1e-6


def profiles(
    S0: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    steps: np.ndarray,
    *,
    backend: Backend = "auto",
    rule: str,
) -> np.ndarray:
    """States after each of the sorted, distinct ``steps``, for a batch of parameter sets
    under the exchange ``rule`` (no default: a caller must pass the scene's own).

    One march of the engine (:func:`markovmix.engine.march.march`) to ``steps[-1]``, which
    stores the states at ``steps`` and nothing else.

    Parameters
    ----------
    S0 : array (N, m), every cell full
    nu : array (B, N, N); d : array (B,)
    steps : sorted distinct ints >= 0
    backend : the engine's backend
    rule : the exchange rule (the scene's ``rule``)

    Returns
    -------
    array (B, K, N, m) with ``K = len(steps)``

    Raises
    ------
    FitError
        A parameter set outside :func:`validity_bound` <= 1 left the validity
        region during the march (cannot happen inside a fit's box).
    """
    B = nu.shape[0]
    steps = np.asarray(steps, dtype=np.int64)
    if steps.size == 0:
        return np.empty((B, 0) + S0.shape)
    try:
        run = march(
            np.broadcast_to(S0, (B,) + S0.shape),
            nu,
            d,
            int(steps[-1]),
            observe=Observe(sigma=False, states=steps),
            backend=backend,
            rule=rule,
        )
    except ValidityError as exc:
        raise FitError(
            f"parameter set {exc.batch} left the validity region at transition "
            f"{exc.transition}, cell {exc.cell} (value {exc.value:.3g}); keep 2d + rates "
            "within validity_bound <= 1 (docs/numerics.md)"
        ) from None
    assert run.states is not None
    return np.ascontiguousarray(run.states.transpose(1, 0, 2, 3))


def check_unscheduled(scene: Scene | PhysicalScene, what: str) -> None:
    """Refuse a scene with a schedule: the fits and the synthetic data run the scene's own
    fields as one stage (one march from its initial state), so a schedule's stages and
    inversions would be dropped in silence and another run modelled."""
    if scene.schedule is not None:
        raise FitError(
            f"scene {scene.name or '?'} has a schedule of {len(scene.schedule)} stage(s), but "
            f"{what} runs the scene's own fields as one stage and would model another run; "
            "remove the schedule (a scene of one stage, with that stage's fields), and give "
            "each stage's measurements their own scene"
        )


class FitModel:
    """A scene and a data set compiled once: predictions for batches of parameter vectors.

    ``predict(X)`` with ``X`` of shape ``(B, p)`` (values of the free parameters)
    returns the model's fractions at the measured points, ``(B, n)``; no
    :class:`~markovmix.scene.spec.Scene` is built or validated on the way.
    """

    def __init__(
        self,
        scene: Scene,
        data: Measurements,
        params: Sequence[Parameter],
        *,
        backend: Backend = "auto",
    ) -> None:
        if tuple(scene.component_names) != tuple(data.names) or scene.cells != data.cells:
            raise FitError(
                f"{data.source}: the measurements were read for components {list(data.names)} "
                f"and {data.cells} cells, but the scene has {scene.component_names} and "
                f"{scene.cells}; load the data with the scene you fit"
            )
        if data.n and data.max_step > scene.steps:  # the loader checked another scene
            raise FitError(
                f"{data.source}: the measurements reach transition {data.max_step}, past the "
                f"scene's last transition {scene.steps} (its steps), and a fit takes its "
                "horizon from the scene; load the data with the scene you fit, or raise "
                "its steps if the run was that long"
            )
        check_unscheduled(scene, "a fit")
        c = compile_scene(scene)
        self.S0, self.nu0, self.d0 = c.state, c.nu, c.d
        self.params = list(params)
        self.steps = data.steps
        self._pos = np.searchsorted(self.steps, data.step)
        self._comp, self._cell = data.component, data.cell
        self.fraction = data.fraction
        self.sd = data.sd
        self.weights = 1.0 / data.sd if data.sd is not None else np.ones(data.n)
        self.backend = backend
        self.rule = scene.rule

    @property
    def x0(self) -> np.ndarray:
        """The scene's values of the free parameters."""
        return np.array([self.d0 if not p.is_rate else self.nu0[p.a, p.b] for p in self.params])

    def arrays(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rates ``(B, N, N)`` and dispersions ``(B,)`` for parameter vectors ``X (B, p)``."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        B = X.shape[0]
        nu = np.broadcast_to(self.nu0, (B,) + self.nu0.shape).copy()
        d = np.full(B, self.d0)
        for i, p in enumerate(self.params):
            if p.is_rate:
                nu[:, p.a, p.b] = X[:, i]
            else:
                d[:] = X[:, i]
        return nu, d

    def profiles(self, X: np.ndarray) -> np.ndarray:
        """States at the measured steps, ``(B, K, N, m)``."""
        nu, d = self.arrays(X)
        return profiles(self.S0, nu, d, self.steps, backend=self.backend, rule=self.rule)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Model fractions at the measured points, ``(B, n)``."""
        P = self.profiles(X)
        return P[:, self._pos, self._comp, self._cell]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """``r_i = (model_i(x) - f_i) / s_i``, shape ``(n,)``."""
        return (self.predict(np.asarray(x)[None])[0] - self.fraction) * self.weights

    def jacobian(
        self,
        x: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        *,
        transform: Callable[[np.ndarray], np.ndarray] | None = None,
        valid: Callable[[np.ndarray], bool] | None = None,
    ) -> np.ndarray:
        """``dr/dx`` by second-order differences from one batched march.

        Central ``(r(x+h) - r(x-h)) / 2h`` inside the box; at a bound the
        one-sided ``(-3 r(x) + 4 r(x+-h) - r(x+-2h)) / (+-2h)``, so no point
        leaves the box. ``h`` is :data:`FD_STEP`.

        Parameters
        ----------
        x, lo, hi : the point and its box
        transform : maps a batch of vectors ``(B, p)`` to parameter vectors, when ``x``
            lives in the optimiser's coordinates (the fit's reparametrisation of ``d``)
        valid : a test of a parameter vector; where ``x + h e_i`` fails it, the
            backward formula is used (the validity bound is non-decreasing, so
            the lower side stays valid)
        """
        x = np.asarray(x, dtype=float)
        p = x.size
        h = FD_STEP
        X = np.repeat(x[None], 2 * p + 1, axis=0)
        mode = np.zeros(p, dtype=int)  # 0 central, +1 forward, -1 backward
        for i in range(p):
            up = x.copy()
            up[i] += h
            if x[i] - h < lo[i]:
                mode[i] = 1
            elif x[i] + h > hi[i] or (valid is not None and not valid(up)):
                mode[i] = -1
            if mode[i] == 0:
                X[2 * i, i] += h
                X[2 * i + 1, i] -= h
            else:
                X[2 * i, i] += mode[i] * h
                X[2 * i + 1, i] += mode[i] * 2 * h
        R = (self.predict(X if transform is None else transform(X)) - self.fraction) * self.weights
        J = np.empty((R.shape[1], p))
        for i in range(p):
            if mode[i] == 0:
                J[:, i] = (R[2 * i] - R[2 * i + 1]) / (2 * h)
            else:
                J[:, i] = (-3 * R[-1] + 4 * R[2 * i] - R[2 * i + 1]) / (mode[i] * 2 * h)
        return J


def linear_covariance(J: np.ndarray, s2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """The linearised covariance ``cov = s^2 (J^T J)^-1`` of least-squares estimates, their
    standard errors ``sqrt(diag cov)`` and correlations ``cov_ij / sqrt(cov_ii cov_jj)``.

    ``(J^T J)^-1 = V diag(1/sv^2) V^T`` through the SVD of ``J``, which keeps the
    conditioning of ``J``, not of ``J^T J``. Where ``J`` is rank deficient (or ``s2`` not
    finite) the parameters are not all determined: infinite errors, NaN correlations and
    ``False`` as the last value.
    """
    p = J.shape[1]
    _, sv, Vt = np.linalg.svd(J, full_matrices=False)
    tol = np.finfo(float).eps * max(J.shape) * (sv[0] if sv.size else 0.0)
    if sv.size == p and sv[-1] > tol and np.isfinite(s2):
        cov = (Vt.T / sv**2) @ Vt * s2
        se = np.sqrt(np.diag(cov))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(se, se)
        ok = True
    else:
        cov = np.full((p, p), np.inf)
        se = np.full(p, np.inf)
        corr = np.full((p, p), np.nan)
        ok = False
    np.fill_diagonal(corr, 1.0)
    return cov, se, corr, ok
