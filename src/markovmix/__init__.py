"""markovmix: a nonlinear Markov chain cell model of mixing and segregation of
N-component particulate solids (after Mizonov et al., Particuology 31, 2017)."""

from importlib import metadata as _metadata

from .compile import Compiled, compile_scene
from .designs import DesignResult, design
from .engine import Observe, Run, march
from .errors import MarkovmixError, SceneLoadError, ValidityError, format_validation_error
from .files import builtin_scenes
from .kernel import (
    dense,
    displaceable,
    segregation_probabilities,
    transition_matrices,
    validity_bound,
)
from .loaders import load_scene
from .observables import sigma, sigma_mixture
from .result import Result
from .simulate import simulate, simulate_batch
from .spec import Component, Scene
from .sweeps import SweepResult, sweep
from .uncertainty import Prediction, predict

try:  # one place for the version: the package metadata, written from pyproject.toml
    __version__ = _metadata.version("markovmix")
except _metadata.PackageNotFoundError:  # pragma: no cover - a source tree that was not installed
    __version__ = "0+unknown"

__all__ = [
    "Component",
    "Compiled",
    "DesignResult",
    "Prediction",
    "SweepResult",
    "design",
    "predict",
    "sweep",
    "Observe",
    "Run",
    "MarkovmixError",
    "Result",
    "Scene",
    "SceneLoadError",
    "ValidityError",
    "builtin_scenes",
    "compile_scene",
    "dense",
    "displaceable",
    "format_validation_error",
    "load_scene",
    "march",
    "segregation_probabilities",
    "sigma",
    "sigma_mixture",
    "simulate",
    "simulate_batch",
    "transition_matrices",
    "validity_bound",
]
