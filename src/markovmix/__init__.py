"""markovmix: a nonlinear Markov chain cell model of mixing and segregation of
N-component particulate solids (after Mizonov et al., Particuology 31, 2017).

The user API, by layer:

- scenes: :class:`Scene`, :class:`Component`, :class:`PhysicalScene` with its
  :class:`Layer`, :func:`paper_experiment`, :func:`load_scene`, :func:`load_physical`,
  :func:`builtin_scenes`;
- running: :func:`simulate`, :func:`simulate_batch`, :class:`Result`; the engine's own entry
  point on arrays, :func:`march` with :class:`Observe` and :class:`Run`,
  :func:`compile_scene`, :func:`validity_bound`; :func:`write_result` and
  :class:`ProgressBar`;
- mixing quality: :func:`sigma`, :func:`sigma_mixture`, :func:`measure_components`,
  :func:`measure_mixture`, :func:`optimum_details`, :class:`Quality`, :class:`Sample` (what a
  sample holds, for Lacey's random-mixture variance);
- the continuous-time model and the steady state: :func:`solve_continuous`,
  :func:`solve_steady`; the convergence study, :func:`convergence_study`;
- fitting: :func:`fit` (chain scenes), :func:`fit_physical` (physical units), the
  measurements (:func:`load_measurements`, :func:`load_depth_measurements`), synthetic data
  (:func:`synthesize`, :func:`synthesize_physical`) and the thin-layer helpers
  (:func:`half_arrival_time`, :func:`segregation_velocity`, :func:`segregation_rate`);
- many scenes: :func:`sweep`, :func:`design`, :func:`predict`;
- errors: :class:`MarkovmixError` and its kinds.

The subpackages are the layers (``markovmix.engine``, ``markovmix.scene``, ...,
CONTRIBUTING.md): importable and documented, but where a name lives inside them is not a
promise; the names above are.
"""

from importlib import import_module as _import_module
from importlib import metadata as _metadata
from typing import Any as _Any

from markovmix.engine.kernel import (  # noqa: F401 - kernel functions kept importable from here
    dense,
    displaceable,
    segregation_probabilities,
    transition_matrices,
    validity_bound,
)
from markovmix.engine.march import Observe, Run, march
from markovmix.errors import (
    ContinuousSolveError,
    DataError,
    FitError,
    MarkovmixError,
    PhysicalSceneError,
    PlottingUnavailable,
    ResourceError,
    SceneLoadError,
    SteadyStateError,
    ValidityError,
    format_validation_error,
)
from markovmix.fitting.data import (
    DepthMeasurements,
    Measurements,
    load_depth_measurements,
    load_measurements,
)
from markovmix.fitting.thin_layer import half_arrival_time, segregation_rate, segregation_velocity
from markovmix.io.files import builtin_scenes
from markovmix.io.progress import ProgressBar
from markovmix.measures.lacey import Sample
from markovmix.measures.observables import (
    measure_components,
    measure_mixture,
    optimum_details,
    sigma,
    sigma_mixture,
)
from markovmix.measures.quality import Quality
from markovmix.results.batch import BatchResult
from markovmix.results.chain import Result
from markovmix.results.export import write_result
from markovmix.scene.compile import Compiled, compile_scene
from markovmix.scene.grid import Flow
from markovmix.scene.loaders import load_physical, load_scene
from markovmix.scene.physical import Layer, PhysicalFlow, PhysicalScene, paper_experiment
from markovmix.scene.spec import Component, Scene
from markovmix.solvers.chain import simulate, simulate_batch
from markovmix.solvers.rtd import ResidenceTime, rtd
from markovmix.studies.design import DesignResult, design
from markovmix.studies.sweep import SweepResult, sweep
from markovmix.studies.uncertainty import Prediction, predict

try:  # one place for the version: the package metadata, written from pyproject.toml
    __version__ = _metadata.version("markovmix")
except _metadata.PackageNotFoundError:  # pragma: no cover - a source tree that was not installed
    __version__ = "0+unknown"

# the ODE, steady-state and fitting layers import scipy's integrators and optimisers, which
# a plain run never needs: they load on first use, so that `markovmix run` stays quick
_LAZY = {
    "solve_continuous": "solvers.continuous",
    "ContinuousResult": "solvers.continuous",
    "solve_steady": "solvers.steady",
    "SteadyResult": "solvers.steady",
    "fit": "fitting.chain",
    "FitResult": "fitting.result",
    "synthesize": "fitting.synthetic",
    "fit_physical": "fitting.physical",
    "PhysicalFitResult": "fitting.result",
    "synthesize_physical": "fitting.synthetic",
    "convergence_study": "solvers.convergence",
    "ConvergenceStudy": "solvers.convergence",
}


def __getattr__(name: str) -> _Any:
    if name in _LAZY:
        value = getattr(_import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'markovmix' has no attribute {name!r}")


def __dir__() -> list[str]:
    # the lazy names too, so that help() and completion show the whole API
    return sorted(set(globals()) | set(__all__))


__all__ = [
    # scenes
    "Component",
    "Flow",
    "Layer",
    "PhysicalFlow",
    "PhysicalScene",
    "Scene",
    "builtin_scenes",
    "load_physical",
    "load_scene",
    "paper_experiment",
    # running
    "BatchResult",
    "Compiled",
    "Observe",
    "ProgressBar",
    "Result",
    "Run",
    "compile_scene",
    "march",
    "ResidenceTime",
    "rtd",
    "simulate",
    "simulate_batch",
    "validity_bound",
    "write_result",
    # mixing quality
    "measure_components",
    "measure_mixture",
    "optimum_details",
    "Quality",
    "Sample",
    "sigma",
    "sigma_mixture",
    # continuous model, steady state
    "ContinuousResult",
    "ConvergenceStudy",
    "SteadyResult",
    "convergence_study",
    "solve_continuous",
    "solve_steady",
    # fitting
    "DepthMeasurements",
    "FitResult",
    "Measurements",
    "PhysicalFitResult",
    "fit",
    "fit_physical",
    "half_arrival_time",
    "load_depth_measurements",
    "load_measurements",
    "segregation_rate",
    "segregation_velocity",
    "synthesize",
    "synthesize_physical",
    # many scenes
    "DesignResult",
    "Prediction",
    "SweepResult",
    "design",
    "predict",
    "sweep",
    # errors (markovmix.errors)
    "MarkovmixError",
    "ContinuousSolveError",
    "DataError",
    "FitError",
    "PhysicalSceneError",
    "PlottingUnavailable",
    "ResourceError",
    "SceneLoadError",
    "SteadyStateError",
    "ValidityError",
    "format_validation_error",
]
