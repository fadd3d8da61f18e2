"""The continuous model and the convergence study refuse what their solvers cannot take,
with the field, the value and the fix, before any memory or time is spent."""

from __future__ import annotations

import numpy as np
import pytest

import markovmix as mm
from markovmix.solvers import convergence as conv
from markovmix.solvers.convergence import convergence_study


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"t_eval": [0.0, np.nan]}, "finite times"),
        ({"t_eval": [0.0, np.inf]}, "finite times"),
        ({"t_eval": [0.0, 0.0, 1.0]}, "strictly increasing"),
        ({"t_eval": "abc"}, "give the output times as numbers"),
        ({"max_step": 0}, "max_step is 0"),
        ({"max_step": -1.0}, "max_step is -1.0"),
        ({"rtol": np.nan}, "rtol is nan"),
    ],
)
def test_bad_solver_arguments_are_clear_errors(kw, message):
    with pytest.raises(mm.MarkovmixError, match=message):
        mm.solve_continuous(mm.paper_experiment(7), **kw)


def test_a_numpy_float_tolerance_is_a_tolerance():
    r = mm.solve_continuous(mm.paper_experiment(7), rtol=np.float32(1e-6))
    assert r.rtol == pytest.approx(1e-6)


@pytest.mark.parametrize("scene", ["paper-experiment", None])
def test_a_scene_that_is_not_a_scene_is_named(scene):
    with pytest.raises(mm.MarkovmixError, match="give a Scene or PhysicalScene"):
        mm.solve_continuous(scene)


def test_a_continuous_model_too_large_for_memory_is_refused_before_it_allocates():
    # 10^7 cells: the Jacobian's pattern alone took 687 MB, and the solver's history more
    with pytest.raises(mm.MarkovmixError, match="not enough memory: the continuous model"):
        mm.solve_continuous(mm.paper_experiment(7), cells=10**7)


@pytest.mark.slow
def test_the_study_orders_default_to_the_schemes_own(monkeypatch):
    # The three studies differ only in the order their Richardson reference assumes, so
    # they integrate the same three levels: each level is integrated once and handed to the
    # other two studies (a third of the time; the integration is not what is guarded here,
    # the convergence tests integrate their own levels).
    seen: dict = {}
    real = conv.run_continuous_level

    def once(scene, m, **kw):
        key = (scene.model_dump_json(), m, repr(sorted(kw.items())))
        if key not in seen:
            seen[key] = real(scene, m, **kw)
        return seen[key]

    monkeypatch.setattr(conv, "run_continuous_level", once)
    kw = dict(levels=(14, 28, 56), times=(1.0, 2.0), model="continuous", rtol=1e-8, atol=1e-10)
    # muscl is second order: its Richardson reference assumes 2 unless told otherwise
    ref = convergence_study(scheme="muscl", **kw).richardson
    two = convergence_study(scheme="muscl", order=2, **kw).richardson
    one = convergence_study(scheme="muscl", order=1, **kw).richardson
    assert ref.keys() == two.keys()
    for q in ref:
        np.testing.assert_array_equal(ref[q], two[q])
    assert any(not np.array_equal(ref[q], one[q]) for q in ref)
    assert len(seen) == 3  # the three studies shared their three levels


@pytest.mark.parametrize("order", [0, -1.0, np.nan, True])
def test_a_meaningless_order_is_refused(order):
    with pytest.raises(mm.MarkovmixError, match="give the scheme's order > 0"):
        convergence_study(order=order)


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"scene": mm.load_scene("paper-experiment")}, "refines a PhysicalScene"),
        ({"coarse": 0}, "coarse is 0"),
        ({"times": (float("nan"),)}, "give profile times > 0"),
        ({"times": (1.0, 1.0)}, "give each profile time once"),
        ({"times": (-1.0,)}, "give profile times > 0"),
        # after the end the continuous model would integrate on, for as long as asked
        ({"times": (11.0,), "model": "continuous"}, "11 is after the end of the scene"),
        ({"times": "abc"}, "give profile times as numbers"),
        ({"levels": (7.5, 15, 30)}, "give whole numbers of cells"),
        ({"levels": (0, 0, 0)}, "three cell counts >= 1, each twice the previous"),
        ({"coarse": 14}, "more layers than the 7 cells of the first level"),
        ({"coarse": 3}, "level m = 7 is not a multiple of the 3 coarse layers"),
    ],
)
def test_bad_study_arguments_are_clear_errors(kw, message):
    with pytest.raises(mm.MarkovmixError, match=message):
        convergence_study(**kw)
