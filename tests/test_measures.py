"""Measures of mixing quality, optima with their windows, specifications and compromises:
hand-computed values, properties, and what a run reports."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import markovmix as mm
from markovmix.errors import MarkovmixError
from markovmix.measures.observables import (
    MEASURES,
    compromise,
    format_value,
    measure_components,
    measure_mixture,
    optimum_details,
    sigma,
    sigma_mixture,
    spec_ratios,
    spec_windows,
    weighted_compromise,
    windows,
)


def test_measures_by_hand():
    # p = (0.3, 0.7), sigma = (0.2, 0.2)
    S = np.array([[0.5, 0.1], [0.5, 0.9]])
    sig, p = sigma(S), S.mean(axis=1)
    np.testing.assert_allclose(sig, [0.2, 0.2])
    np.testing.assert_allclose(measure_components("rsd", sig, p), [0.2 / 0.3, 0.2 / 0.7])
    np.testing.assert_allclose(
        measure_mixture("rsd", sig, p), math.sqrt(((0.2 / 0.3) ** 2 + (0.2 / 0.7) ** 2) / 2)
    )
    np.testing.assert_allclose(measure_components("intensity", sig, p), [0.04 / 0.21] * 2)
    np.testing.assert_allclose(measure_mixture("intensity", sig, p), 0.08 / 0.42)
    np.testing.assert_allclose(measure_components("lacey", sig, p), [1 - 0.04 / 0.21] * 2)
    # with 10 particles per cell the random-mixture variance is p(1-p)/10
    np.testing.assert_allclose(
        measure_components("lacey", sig, p, 10), [(0.21 - 0.04) / (0.21 - 0.021)] * 2
    )
    np.testing.assert_allclose(measure_mixture("lacey", sig, p, 10), (0.42 - 0.08) / (0.42 - 0.042))
    np.testing.assert_array_equal(measure_components("sigma", sig, p), sig)
    np.testing.assert_array_equal(measure_mixture("sigma", sig, p), mm.sigma_mixture(sig))


def test_segregated_and_mixed_extremes():
    layered = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 1.0, 1.0]])
    mixed = np.full((2, 4), 0.5)
    for S, intensity in ((layered, 1.0), (mixed, 0.0)):
        sig, p = sigma(S), S.mean(axis=1)
        np.testing.assert_allclose(measure_components("intensity", sig, p), [intensity] * 2)
        np.testing.assert_allclose(measure_mixture("intensity", sig, p), intensity)
        np.testing.assert_allclose(measure_mixture("lacey", sig, p), 1 - intensity, atol=1e-15)


def test_absent_or_lone_component_is_perfectly_mixed_without_warnings():
    # np.seterr(all="raise") in conftest: a 0/0 would raise here
    S = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.5], [0.0, 1.0, 0.5]])
    sig, p = sigma(S), S.mean(axis=1)
    for name in ("rsd", "intensity"):
        v = measure_components(name, sig, p)
        assert v[0] == 0.0 and np.all(np.isfinite(v))
    assert measure_components("lacey", sig, p)[0] == 1.0
    lone = np.ones((1, 5))
    for name in MEASURES:
        v = measure_mixture(name, sigma(lone), lone.mean(axis=1))
        assert v == (1.0 if name == "lacey" else 0.0)


full_states = arrays(
    float, st.tuples(st.integers(2, 4), st.integers(1, 6)), elements=st.floats(0.01, 1.0)
).map(lambda a: a / a.sum(axis=0))


@given(full_states)
def test_measure_properties(S):
    sig, p = sigma(S), S.mean(axis=1)
    intensity = measure_components("intensity", sig, p)
    # a fraction in [0, 1] with mean p has variance at most p(1-p): intensity in [0, 1]
    assert np.all(intensity >= 0) and np.all(intensity <= 1 + 1e-12)
    mix = measure_mixture("intensity", sig, p)
    assert 0 <= mix <= 1 + 1e-12
    np.testing.assert_allclose(measure_mixture("lacey", sig, p), 1 - mix)
    np.testing.assert_allclose(measure_components("rsd", sig, p) * p, sig, atol=1e-15)
    if S.shape[0] == 2:  # binary: sigma_1 = sigma_2 and p1(1-p1) = p2(1-p2)
        np.testing.assert_allclose(intensity, [mix, mix], rtol=1e-9, atol=1e-15)


def test_optimum_details_by_hand():
    c = np.array([3.0, 2.0, 1.0, 1.5, 0.5, 0.52, 0.6, 0.55])
    d = optimum_details(c, 0.1)
    # the window keeps 90 % of the improvement 3 -> 0.5: |c - 0.5| <= 0.25, steps 4..7
    assert d == {"global": 4, "first_local": 2, "window": [4, 7], "at_end": False}
    assert optimum_details(c, 0.0)["window"] == [4, 4]
    falling = np.array([3.0, 2.0, 1.0, 0.5])
    assert optimum_details(falling) == {
        "global": 3,
        "first_local": 3,
        "window": [3, 3],
        "at_end": True,
    }
    assert optimum_details(np.array([1.0]))["at_end"] is False  # no transition run
    # ties and a flat tail go to the earliest step, and are not "at the end"
    flat = np.array([2.0, 1.0, 1.0, 1.0])
    assert optimum_details(flat) == {
        "global": 1,
        "first_local": 1,
        "window": [1, 3],
        "at_end": False,
    }
    # higher is better: Lacey's index
    lacey = np.array([0.0, 0.5, 0.9, 0.8, 0.95, 0.96])
    d = optimum_details(lacey, 0.05, higher_is_better=True)
    assert d == {"global": 5, "first_local": 2, "window": [4, 5], "at_end": True}


@pytest.mark.parametrize("name", ["binary", "paper-ternary", "paper-experiment"])
def test_a_window_means_the_same_on_every_measure(name):
    # Lacey's index is 1 - intensity, rescaled by 1 / (1 - 1/n) with particles: the same
    # curve in another scale, so the same windows; relative to |M*| ~ 1 its 5 % band was
    # twenty times as wide as the intensity's
    r = mm.simulate(mm.load_scene(name))
    intensity = r.measure("intensity").details
    assert r.measure("lacey").details == intensity
    assert r.measure("lacey", particles=50).details == intensity
    # and the curve inside the window has kept 95 % of its gain, on each measure
    for measure in ("sigma", "rsd", "intensity", "lacey"):
        q = r.measure(measure)
        b = -q.mixture if q.higher_is_better else q.mixture
        g = q.details["mixture"]["global"]
        k0, k1 = q.details["mixture"]["window"]
        assert np.all(b[k0 : k1 + 1] - b[g] <= 0.05 * (b[0] - b[g]) * (1 + 1e-12)), measure


def test_round_off_prints_as_zero():
    # a pure cell's Lacey index is 1 - 1.0000000000000002
    r = mm.simulate(mm.load_scene("paper-ternary"), steps=30)
    q = r.measure("lacey")
    assert q.mixture[0] != 0 and abs(q.mixture[0]) < 1e-15
    text = "\n".join(q.lines())
    assert "initial 0," in text and "e-16" not in text
    assert format_value(-2.220446049250313e-16) == "0" and format_value(0.0813961) == "0.0813961"


def test_ulp_wiggles_in_a_settled_tail_make_no_minimum():
    tail = 0.1 + np.array([0, 1, -1, 2, 0, -2, 1]) * 1e-17
    c = np.concatenate([[1.0, 0.5], tail])
    d = optimum_details(c)
    assert d["global"] == 2 and d["first_local"] == 2 and not d["at_end"]


curves = arrays(float, st.integers(1, 40), elements=st.floats(-10, 10))


@given(curves, st.floats(0, 0.9), st.booleans())
def test_optimum_details_properties(c, tol, hib):
    d = optimum_details(c, tol, higher_is_better=hib)
    b = -c if hib else c
    g, first, (k0, k1) = d["global"], d["first_local"], d["window"]
    eps = 1e-10 * (b.max() - b.min())
    assert b[g] <= b.min() + eps and np.all(b[:g] > b.min() + eps)
    assert first <= g and b[first] <= b[: first + 1].min() + eps
    assert k0 <= g <= k1
    within = np.abs(b - b.min()) <= tol * abs(b[0] - b.min()) + eps
    assert np.all(within[k0 : k1 + 1])
    assert (k0 == 0 or not within[k0 - 1]) and (k1 == len(c) - 1 or not within[k1 + 1])
    assert d["at_end"] == (len(c) > 1 and g == len(c) - 1)
    assert d == optimum_details(-c, tol, higher_is_better=not hib)


def test_windows_and_spec():
    assert windows([False, True, True, False, True]) == [[1, 2], [4, 4]]
    assert windows([True, True]) == [[0, 1]]
    assert windows([False]) == []
    values = np.array([[0.3, 0.2], [0.1, 0.2], [0.04, 0.09], [0.05, 0.07], [0.2, 0.05]])
    r = spec_ratios(values, np.array([0.05, 0.08]))
    assert spec_windows(r) == [[3, 3]]
    # worst ratios per step: 6, 2.5, 1.125, 1.0, 4
    assert compromise(r) == 3
    lacey = np.array([[0.0, 0.5], [0.9, 0.8], [0.95, 0.9]])
    r = spec_ratios(lacey, np.array([0.9, 0.85]), higher_is_better=True)
    assert r[0, 0] == np.inf and spec_windows(r) == [[2, 2]] and compromise(r) == 2
    # weighted: only the second component counts
    assert weighted_compromise(values, np.array([0.0, 1.0])) == 4
    assert weighted_compromise(lacey, np.array([1.0, 1.0]), higher_is_better=True) == 2
    with pytest.raises(ValueError, match="thresholds"):
        spec_ratios(values, np.array([0.05, 0.0]))
    with pytest.raises(ValueError, match="weights"):
        weighted_compromise(values, np.array([0.0, 0.0]))


@given(arrays(float, st.tuples(st.integers(1, 30), st.integers(1, 3)), elements=st.floats(0, 2)))
def test_spec_windows_and_compromise_properties(values):
    r = spec_ratios(values, np.ones(values.shape[1]))
    ok = np.max(r, axis=1) <= 1
    covered = np.zeros(len(ok), bool)
    for k0, k1 in spec_windows(r):
        covered[k0 : k1 + 1] = True
    np.testing.assert_array_equal(covered, ok)
    k = compromise(r)
    assert np.max(r[k]) <= np.min(np.max(r, axis=1))


# -- on a run ----------------------------------------------------------------


@pytest.fixture(scope="module")
def ternary():
    return mm.simulate(mm.load_scene("paper-ternary"), steps=100)


def test_default_measure_is_sigma_with_the_paper_optima(ternary):
    q = ternary.measure()
    assert q.measure == "sigma"
    np.testing.assert_array_equal(q.values, ternary.sigma)
    np.testing.assert_array_equal(q.mixture, ternary.sigma_mixture)
    assert (
        q.optimum
        == ternary.optimum
        == {"mixture": 20, "components": {"fine": 12, "middle": 41, "coarse": 21}}
    )
    # the window keeps 95 % of sigma's improvement from 0.436 to 0.081 (it was [18, 23]
    # when it was 5 % of the minimum itself, a band that means another thing on each
    # measure: docs/model.md)
    assert q.details["mixture"] == {
        "global": 20,
        "first_local": 20,
        "window": [15, 29],
        "at_end": False,
    }
    sig = ternary.sigma_mixture
    k0, k1 = q.details["mixture"]["window"]
    band = 0.05 * (sig[0] - sig[20])
    assert np.all(sig[k0 : k1 + 1] - sig[20] <= band)
    assert sig[k0 - 1] - sig[20] > band and sig[k1 + 1] - sig[20] > band


def test_measures_on_a_run(ternary):
    p = ternary.mean_fractions
    np.testing.assert_allclose(p, [1 / 7, 2 / 7, 4 / 7], rtol=1e-14)
    rsd = ternary.measure("rsd")
    np.testing.assert_allclose(rsd.values, ternary.sigma / p)
    lacey = ternary.measure("lacey", particles=100)
    assert lacey.higher_is_better
    # Lacey's index is a decreasing function of sigma_a: same optima as sigma
    assert lacey.optimum["components"] == ternary.optimum_components
    assert ternary.measure("intensity").optimum["components"] == ternary.optimum_components


def test_curve_still_falling_says_run_longer(ternary):
    short = mm.simulate(mm.load_scene("paper-ternary"), steps=10)
    q = short.measure()
    assert q.details["mixture"]["at_end"] and q.optimum["mixture"] == 10
    assert "whole mixture: optimum after 10 transitions" in short.summary()
    assert "still improving at the end of the run: run longer" in short.summary()


def test_spec_and_compromise_on_a_run(ternary):
    q = ternary.measure("rsd", spec={"fine": 0.5, "middle": 0.5, "coarse": 0.2})
    r = q.spec_ratios
    assert r.shape == (101, 3)
    assert q.spec_windows == spec_windows(r) == [[14, 17]]
    for k0, k1 in q.spec_windows:
        assert np.all(q.values[k0 : k1 + 1] <= [0.5, 0.5, 0.2])
    assert q.compromise == compromise(r)
    text = ternary.summary(q)
    assert "spec on rsd (fine <= 0.5, middle <= 0.5, coarse <= 0.2): met during 14-17" in text
    assert f"compromise: after {q.compromise} transitions" in text
    d = ternary.to_dict(q)
    assert d["measure"] == "rsd" and d["spec_windows"] == q.spec_windows
    assert d["compromise"] == q.compromise and "compromise_time" not in d
    assert np.array(d["measure_values"]).shape == (101, 3) and len(d["measure_mixture"]) == 101
    assert d["optimum"] == q.optimum
    assert set(d["optimum_details"]["components"]) == {"fine", "middle", "coarse"}
    w = ternary.measure("rsd", weights={"coarse": 1})
    assert w.compromise == w.optimum["components"]["coarse"]


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"name": "homogeneity"}, "measure is 'homogeneity'; use one of sigma, rsd"),
        ({"tolerance": 1.5}, r"tolerance is 1.5; give a fraction in \[0, 1\)"),
        ({"tolerance": -0.1}, "tolerance is -0.1"),
        ({"name": "lacey", "particles": 1}, "particles is 1; give the number of particles"),
        ({"name": "rsd", "particles": 10}, "particles is used only by the measure 'lacey'"),
        ({"spec": {"dust": 0.1}}, r"unknown component\(s\) \['dust'\]"),
        ({"spec": {"fine": 0}}, "the threshold of fine is 0"),
        ({"spec": {"fine": 0.1}, "weights": {"fine": 1}}, "give only one of them"),
        ({"weights": {"fine": -1}}, "the weight of fine is -1"),
    ],
)
def test_bad_measure_arguments(ternary, kw, match):
    name = kw.pop("name", "sigma")
    with pytest.raises(MarkovmixError, match=match):
        ternary.measure(name, **kw)


def test_absent_component_in_a_run_is_noted_not_nan():
    scene = mm.load_scene("paper-ternary").replace(
        initial_state=[[1, 0, 0, 0, 0, 0, 0], [0] * 7, [0, 1, 1, 1, 1, 1, 1]]
    )
    r = mm.simulate(scene, steps=30)
    for name in ("rsd", "intensity", "lacey"):
        q = r.measure(name)
        assert np.all(np.isfinite(q.values)) and np.all(np.isfinite(q.mixture))
        assert np.all(q.values[:, 1] == (1.0 if name == "lacey" else 0.0))
        assert (
            f"middle is absent (mean fraction 0): its {name} is that of a perfect mixture"
            in r.summary(q)
        )
    # the mixture's relative measures are those of the two components present
    np.testing.assert_allclose(
        r.measure("rsd").mixture,
        np.sqrt(np.mean(np.square(r.measure("rsd").values[:, [0, 2]]), axis=1)),
    )
    assert "absent" not in r.summary()  # sigma needs no convention


def test_two_dips_first_local_is_stable_and_a_short_run_says_so():
    # a component whose sigma has two dips (found by a random search): the global minimum
    # moves with the run length, as users saw; the first local one does not, and a run that
    # ends on the way down to the second dip says to run longer
    S = np.zeros((4, 8))
    S[2, 0] = S[1, 4] = 1
    S[0, 1:4] = S[3, 5:] = 1
    scene = mm.Scene(
        name="two-dips",
        components=[mm.Component(name=f"c{a}") for a in range(4)],
        segregation_rates=[
            [0, 0.089, 0.103, 0.066],
            [0, 0, 0.062, 0.149],
            [0, 0, 0, 0.123],
            [0, 0, 0, 0],
        ],
        dispersion=0.08,
        initial_state=S.tolist(),
        steps=100,
    )
    seen = {}
    for steps in (30, 60, 100):
        d = mm.simulate(scene, steps=steps).measure().details["components"]["c1"]
        seen[steps] = (d["global"], d["first_local"], d["at_end"])
    assert seen == {30: (15, 15, False), 60: (60, 15, True), 100: (68, 15, False)}


@given(
    st.integers(1, 12),
    st.integers(0, 40),
    st.integers(0, 2**32 - 1),
    st.booleans(),
)
def test_sigma_mixture_is_bit_for_bit_the_mean_of_the_squares(n, rows, seed, wide):
    # the column-wise sum below 8 components must give numpy's own mean to the last bit
    # (a sweep's table is compared bit for bit), and 8 or more go through numpy's mean
    rng = np.random.default_rng(seed)
    sig = rng.random((rows, n)) * 10.0 ** rng.integers(-150, 150, size=(rows, 1))
    if wide:  # rows far apart in memory, as a view of the engine's scene-major sigma
        sig = np.repeat(sig[:, None], 3, axis=1)[:, 1]
    expected = np.sqrt(np.mean(np.square(sig), axis=-1))
    np.testing.assert_array_equal(sigma_mixture(sig), expected)
    assert sigma_mixture(sig).shape == (rows,)
