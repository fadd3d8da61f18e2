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
from typing import TYPE_CHECKING
from typing import Any as _Any

if TYPE_CHECKING:  # the names as the type checker and readers see them; at run time, _LAZY
    from markovmix.engine.kernel import dense as dense
    from markovmix.engine.kernel import displaceable as displaceable
    from markovmix.engine.kernel import segregation_probabilities as segregation_probabilities
    from markovmix.engine.kernel import transition_matrices as transition_matrices
    from markovmix.engine.kernel import validity_bound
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
    from markovmix.fitting.chain import fit
    from markovmix.fitting.data import (
        DepthMeasurements,
        Measurements,
        load_depth_measurements,
        load_measurements,
    )
    from markovmix.fitting.physical import fit_physical
    from markovmix.fitting.result import FitResult, PhysicalFitResult
    from markovmix.fitting.synthetic import synthesize, synthesize_physical
    from markovmix.fitting.thin_layer import (
        half_arrival_time,
        segregation_rate,
        segregation_velocity,
    )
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
    from markovmix.solvers.continuous import ContinuousResult, solve_continuous
    from markovmix.solvers.convergence import ConvergenceStudy, convergence_study
    from markovmix.solvers.rtd import ResidenceTime, rtd
    from markovmix.solvers.steady import SteadyResult, solve_steady
    from markovmix.studies.design import DesignResult, design
    from markovmix.studies.sweep import SweepResult, sweep
    from markovmix.studies.uncertainty import Prediction, predict

#: The version (from the package metadata, read on first use: see :func:`_version`).
__version__: str

# Every name loads on first use (PEP 562): `import markovmix` and the command line then load
# only the layers a task needs, so that `markovmix run` does not build the pydantic models of
# fitting, studies and physical scenes, nor import scipy's integrators and optimisers. The
# module of each name, below markovmix; the block above must list the same names (a test
# checks that the two agree).
_LAZY: dict[str, str] = {
    **dict.fromkeys(
        [
            "dense",
            "displaceable",
            "segregation_probabilities",
            "transition_matrices",
            "validity_bound",
        ],
        "engine.kernel",
    ),
    **dict.fromkeys(["Observe", "Run", "march"], "engine.march"),
    **dict.fromkeys(
        [
            "ContinuousSolveError",
            "DataError",
            "FitError",
            "MarkovmixError",
            "PhysicalSceneError",
            "PlottingUnavailable",
            "ResourceError",
            "SceneLoadError",
            "SteadyStateError",
            "ValidityError",
            "format_validation_error",
        ],
        "errors",
    ),
    "fit": "fitting.chain",
    **dict.fromkeys(
        ["DepthMeasurements", "Measurements", "load_depth_measurements", "load_measurements"],
        "fitting.data",
    ),
    "fit_physical": "fitting.physical",
    **dict.fromkeys(["FitResult", "PhysicalFitResult"], "fitting.result"),
    **dict.fromkeys(["synthesize", "synthesize_physical"], "fitting.synthetic"),
    **dict.fromkeys(
        ["half_arrival_time", "segregation_rate", "segregation_velocity"], "fitting.thin_layer"
    ),
    "builtin_scenes": "io.files",
    "ProgressBar": "io.progress",
    "Sample": "measures.lacey",
    **dict.fromkeys(
        ["measure_components", "measure_mixture", "optimum_details", "sigma", "sigma_mixture"],
        "measures.observables",
    ),
    "Quality": "measures.quality",
    "BatchResult": "results.batch",
    "Result": "results.chain",
    "write_result": "results.export",
    **dict.fromkeys(["Compiled", "compile_scene"], "scene.compile"),
    "Flow": "scene.grid",
    **dict.fromkeys(["load_physical", "load_scene"], "scene.loaders"),
    **dict.fromkeys(
        ["Layer", "PhysicalFlow", "PhysicalScene", "paper_experiment"], "scene.physical"
    ),
    **dict.fromkeys(["Component", "Scene"], "scene.spec"),
    **dict.fromkeys(["simulate", "simulate_batch"], "solvers.chain"),
    **dict.fromkeys(["ContinuousResult", "solve_continuous"], "solvers.continuous"),
    **dict.fromkeys(["ConvergenceStudy", "convergence_study"], "solvers.convergence"),
    **dict.fromkeys(["ResidenceTime", "rtd"], "solvers.rtd"),
    **dict.fromkeys(["SteadyResult", "solve_steady"], "solvers.steady"),
    **dict.fromkeys(["DesignResult", "design"], "studies.design"),
    **dict.fromkeys(["SweepResult", "sweep"], "studies.sweep"),
    **dict.fromkeys(["Prediction", "predict"], "studies.uncertainty"),
}


def __getattr__(name: str) -> _Any:
    if name in _LAZY:
        value = getattr(_import_module(f"markovmix.{_LAZY[name]}"), name)
        globals()[name] = value  # once loaded, an ordinary attribute
        return value
    if name == "__version__":
        value = _version()
        globals()[name] = value
        return value
    raise AttributeError(f"module 'markovmix' has no attribute {name!r}")


def _version() -> str:
    """One place for the version: the package metadata, written from pyproject.toml (read
    only when asked for: scanning the installed distributions is not free)."""
    from importlib import metadata

    try:
        return metadata.version("markovmix")
    except metadata.PackageNotFoundError:  # pragma: no cover - a source tree not installed
        return "0+unknown"


def __dir__() -> list[str]:
    # the names not loaded yet too, so that help() and completion show the whole API
    return sorted(set(globals()) | set(_LAZY) | {"__version__"})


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
