"""markovmix: a nonlinear Markov chain cell model of mixing and segregation of
N-component particulate solids (after Mizonov et al., Particuology 31, 2017).

The user API, by layer:

- scenes: :class:`Scene`, :class:`Component`, :class:`PhysicalScene`, :func:`load_scene`,
  :func:`builtin_scenes`;
- running: :func:`simulate`, :func:`simulate_batch`, :class:`Result`; the engine's own entry
  point on arrays, :func:`march` with :class:`Observe` and :class:`Run`,
  :func:`compile_scene`, :func:`validity_bound`;
- mixing quality: :func:`sigma`, :func:`sigma_mixture`, :func:`measure_components`,
  :func:`measure_mixture`, :func:`optimum_details`;
- the continuous-time model and the steady state: :func:`solve_continuous`,
  :func:`solve_steady`;
- fitting: :func:`fit` (chain scenes), :func:`fit_physical` (physical units);
- many scenes: :func:`sweep`, :func:`design`, :func:`predict`;
- errors: :class:`MarkovmixError` and its kinds.

Everything else (``markovmix.kernel``, ``markovmix.engine``, ``markovmix.export``, ...) is
internal: importable, documented, but not promised to stay where it is.
"""

from importlib import import_module as _import_module
from importlib import metadata as _metadata
from typing import Any as _Any

from .compile import Compiled, compile_scene
from .designs import DesignResult, design
from .engine import Observe, Run, march
from .errors import MarkovmixError, SceneLoadError, ValidityError, format_validation_error
from .files import builtin_scenes
from .kernel import (  # noqa: F401 - kernel functions kept importable from here
    dense,
    displaceable,
    segregation_probabilities,
    transition_matrices,
    validity_bound,
)
from .loaders import load_scene
from .observables import measure_components, measure_mixture, optimum_details, sigma, sigma_mixture
from .physical import PhysicalScene
from .result import Result
from .simulate import simulate, simulate_batch
from .spec import Component, Scene
from .sweeps import SweepResult, sweep
from .uncertainty import Prediction, predict

try:  # one place for the version: the package metadata, written from pyproject.toml
    __version__ = _metadata.version("markovmix")
except _metadata.PackageNotFoundError:  # pragma: no cover - a source tree that was not installed
    __version__ = "0+unknown"

# the ODE, steady-state and fitting layers import scipy's integrators and optimisers, which
# a plain run never needs: they load on first use, so that `markovmix run` stays quick
_LAZY = {
    "solve_continuous": "continuous",
    "ContinuousResult": "continuous",
    "solve_steady": "steady",
    "SteadyResult": "steady",
    "SteadyStateError": "steady",
    "fit": "fitting",
    "FitResult": "fitting",
    "FitError": "fitting",
    "fit_physical": "physfit",
    "PhysicalFitResult": "physfit",
}


def __getattr__(name: str) -> _Any:
    if name in _LAZY:
        value = getattr(_import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'markovmix' has no attribute {name!r}")


__all__ = [
    # scenes
    "Component",
    "PhysicalScene",
    "Scene",
    "builtin_scenes",
    "load_scene",
    # running
    "Compiled",
    "Observe",
    "Result",
    "Run",
    "compile_scene",
    "march",
    "simulate",
    "simulate_batch",
    "validity_bound",
    # mixing quality
    "measure_components",
    "measure_mixture",
    "optimum_details",
    "sigma",
    "sigma_mixture",
    # continuous model, steady state
    "ContinuousResult",
    "SteadyResult",
    "solve_continuous",
    "solve_steady",
    # fitting
    "FitResult",
    "PhysicalFitResult",
    "fit",
    "fit_physical",
    # many scenes
    "DesignResult",
    "Prediction",
    "SweepResult",
    "design",
    "predict",
    "sweep",
    # errors
    "FitError",
    "MarkovmixError",
    "SceneLoadError",
    "SteadyStateError",
    "ValidityError",
    "format_validation_error",
]
