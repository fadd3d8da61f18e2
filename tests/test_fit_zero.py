"""A free rate whose truth is zero, under the proportional rule: the model jumps where a
rate into a component leaves 0 (docs/numerics.md, section 5), so a search that ends on the
bound 0 has found the other side of the jump. Both fits hold such a rate at exactly 0 as
well and report the better; a rate that starts at 0 leaves it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from markovmix import load_scene
from markovmix.fitting.chain import fit
from markovmix.fitting.optimum import _draws_in_box
from markovmix.fitting.physical import fit_physical
from markovmix.fitting.synthetic import synthesize, synthesize_physical
from markovmix.fitting.zero_rates import flipping, zero_wins
from markovmix.scene.physical import paper_experiment

#: photographed every 30 s = 5 transitions of 0.1 min, for 5.5 min
STEPS = list(range(5, 56, 5))
NU01 = "segregation_rates[0][1]"
V01 = "segregation_velocities[0][1]"


def chain_scene(nu01: float, d: float = 0.2):
    spec = load_scene("paper-experiment").model_dump()
    rates = [list(r) for r in spec["segregation_rates"]]
    rates[0][1] = nu01
    return load_scene({**spec, "segregation_rates": rates, "dispersion": d})


def physical_scene(v01: float, D: float):
    sc = paper_experiment(7, dt="auto", duration=6.0)
    V = [list(r) for r in sc.segregation_velocities]
    V[0][1] = v01
    return sc.replace(dispersion_coefficient=D, segregation_velocities=V)


# -- which rates jump at 0 ------------------------------------------------------------


def test_only_a_rate_whose_component_leaves_the_displaceable_set_jumps():
    nu = np.array([[0, 0.2, 0.3], [0, 0, 0.1], [0, 0, 0]])
    # middle is displaceable through nu01 alone: 0 takes it out of the set
    assert flipping("proportional", nu, [(0, 1)]) == [0]
    # coarse stays displaceable through nu12 when nu02 is 0: continuous there
    assert flipping("proportional", nu, [(0, 2)]) == []
    # both rates into coarse at 0 take it out together, and only together
    assert flipping("proportional", nu, [(0, 2), (1, 2)]) == [0, 1]
    # a rate that sits on 0 counts on the side it is searched from, the positive one
    nu0 = nu.copy()
    nu0[0, 1] = 0.0
    assert flipping("proportional", nu0, [(0, 1)]) == [0]
    # the pairwise rule is continuous in the rates
    assert flipping("pairwise", nu, [(0, 1)]) == []


def test_the_fit_held_at_zero_wins_ties_within_the_searches_tolerance():
    assert zero_wins(100.0, 100.0) and zero_wins(100.0, 100.0 * (1 + 1e-10))
    assert not zero_wins(100.0, 100.0 * (1 + 1e-8))


# -- the chain fit ---------------------------------------------------------------


@pytest.fixture(scope="module")
def zero_truth_data():
    return synthesize(chain_scene(0.0), STEPS, sd=0.02, seed=np.random.default_rng(1))


def test_a_chain_rate_whose_truth_is_zero_is_held_there(zero_truth_data):
    r = fit(chain_scene(0.21, d=0.1), zero_truth_data, ["dispersion", NU01])
    assert r.fixed == (NU01,) and r.parameters[NU01] == 0.0 and r.standard_errors[NU01] == 0.0
    assert r.status == "ok" and r.dof == zero_truth_data.n - 1
    # the oracle: the fit of d alone with the rate 0 in the scene; both searches stop at
    # ftol 1e-12, which leaves d to about 1e-6 of itself (measured: 6e-10)
    alone = fit(chain_scene(0.0, d=0.1), zero_truth_data, ["dispersion"])
    assert r.parameters["dispersion"] == pytest.approx(alone.parameters["dispersion"], rel=1e-6)
    assert r.residual_norm == pytest.approx(alone.residual_norm, rel=1e-6)
    assert abs(r.parameters["dispersion"] - 0.2) < 3 * r.standard_errors["dispersion"]
    note = next(n for n in r.notes if "held at exactly 0" in n)
    assert f"chi2 {r.residual_norm**2:.6g} ({r.dof} dof) with it held at exactly 0" in note
    assert "with it free (ending at" in note
    assert r.scene.segregation_rates[0][1] == 0.0 and r.initial.segregation_rates[0][1] == 0.21
    assert "[held at 0: see the notes]" in r.summary()
    assert "(1 held at 0)" in r.summary().splitlines()[0]
    d = r.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["fixed"] == [NU01] and d["parameters"][NU01] == 0.0
    # a held parameter has zero variance: no correlation with it
    assert d["correlation"]["matrix"][0][1] is None and r.covariance[1, 1] == 0.0


def test_a_chain_rate_that_starts_at_zero_leaves_it(zero_truth_data):
    data = synthesize(chain_scene(0.21), STEPS, sd=0.02, seed=np.random.default_rng(2))
    r = fit(chain_scene(0.0, d=0.1), data, ["dispersion", NU01])
    assert r.fixed == () and r.status == "ok"
    for name, true in (("dispersion", 0.2), (NU01, 0.21)):
        assert abs(r.parameters[name] - true) < 3 * r.standard_errors[name], (name, r.parameters)
    assert any("started segregation_rates[0][1] from 0.1, not from 0" in n for n in r.notes)
    held = next(n for n in r.notes if "reported free" in n)
    assert f"chi2 {r.residual_norm**2:.6g} ({r.dof} dof) with it free" in held
    # the same start on data whose truth is 0: the comparison holds it there
    r0 = fit(chain_scene(0.0, d=0.1), zero_truth_data, ["dispersion", NU01])
    assert r0.fixed == (NU01,)


def test_a_rate_continuous_at_zero_is_not_refitted():
    # coarse stays displaceable through nu12: nu02 may end on 0 like any parameter
    spec = chain_scene(0.21).model_dump()
    spec["segregation_rates"][0][2] = 0.0
    truth = load_scene(spec)
    data = synthesize(truth, STEPS, sd=0.02, seed=np.random.default_rng(3))
    r = fit(
        load_scene({**spec, "dispersion": 0.1}), data, ["dispersion", "segregation_rates[0][2]"]
    )
    assert r.fixed == () and not any("held at exactly 0" in n for n in r.notes)


def test_the_pairwise_rule_is_not_refitted(zero_truth_data):
    pw = load_scene({**chain_scene(0.0).model_dump(), "rule": "pairwise"})
    data = synthesize(pw, STEPS, sd=0.02, seed=np.random.default_rng(4))
    start = load_scene({**chain_scene(0.21, d=0.1).model_dump(), "rule": "pairwise"})
    r = fit(start, data, ["dispersion", NU01])
    assert r.fixed == () and not any("held at exactly 0" in n for n in r.notes)


# -- the physical fit ------------------------------------------------------------


@pytest.fixture(scope="module")
def physical_zero():
    """The case that broke the fit: V[fine][middle] = 0, D = 1.5, sd 0.02; D and that
    velocity free, the velocity's box 0..0.5."""
    truth = physical_scene(0.0, 1.5)
    data = synthesize_physical(truth, np.arange(0.5, 6.01, 0.5), sd=0.02, seed=1)
    start = physical_scene(0.2, 1.0)
    bounds = {V01: (0.0, 0.5), "dispersion_coefficient": (0.0, 5.0)}
    r = fit_physical([(start, data)], ["dispersion_coefficient", V01], bounds=bounds, n_samples=16)
    return truth, data, r


def test_a_physical_velocity_whose_truth_is_zero_is_held_there(physical_zero):
    truth, data, r = physical_zero
    assert r.fixed == (V01,) and r.parameters[V01] == 0.0
    # before: V = 3.4e-24, D = 2.35 [2.28, 2.42], chi2 per dof about 11 and only a
    # note that V ended on a bound
    lo, hi = r.intervals["dispersion_coefficient"]
    assert lo < 1.5 < hi
    assert r.status == "ok" and r.chi2_per_dof < 1.3
    # the free fit's chi2 (about 11 per dof) is far above the level: no positive V is in
    # the interval
    assert r.intervals[V01] == (0.0, 0.0) and r.linear_intervals[V01] == (0.0, 0.0)
    note = next(n for n in r.notes if "held at exactly 0" in n)
    free_chi2 = float(note.split("against chi2 ")[1].split(" ")[0])
    assert free_chi2 > 5 * r.dof
    assert V01 not in r.at_bound
    assert r.scene.segregation_velocities[0][1] == 0.0
    # the oracle: D alone with V = 0 in the scene and the same box for D; the chain's dt is
    # the photographs' spacing over 8 in both (0.0625 min), so both fit one model and stop
    # at ftol 1e-12 (measured: D agree to 6e-9)
    alone = fit_physical(
        [(physical_scene(0.0, 1.0), data)],
        ["dispersion_coefficient"],
        bounds={"dispersion_coefficient": (0.0, 5.0)},
        intervals=False,
        n_samples=0,
    )
    assert alone.experiments[0]["dt"] == r.experiments[0]["dt"]
    assert r.parameters["dispersion_coefficient"] == pytest.approx(
        alone.parameters["dispersion_coefficient"], rel=1e-6
    )


def test_the_optimum_time_draws_keep_a_held_velocity_at_exactly_zero(physical_zero):
    _, _, r = physical_zero
    x = np.array([1.5, 0.0])
    # a covariance with a zero row and column: the eigen-decomposition's rounding would
    # make the held entry tiny and positive, the other side of the jump
    cov = np.array([[0.03**2, 0.0], [0.0, 0.0]])
    Y = _draws_in_box(x, cov, (np.zeros(2), np.array([5.0, 0.5])), 64, 0, [], held=[1])
    assert len(Y) == 64 and np.all(Y[:, 1] == 0.0)
    assert r.optimum_time["interval"][0] < r.optimum_time["mixture"] < r.optimum_time["interval"][1]
