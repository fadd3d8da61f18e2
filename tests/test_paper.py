"""The paper's numerical case (Mizonov et al. 2017, Figs. 2-4) reproduced."""

import numpy as np

import markovmix as mm
from markovmix.engine.reference import reference_run


def test_whole_mixture_optimum_is_20_transitions():
    r = mm.simulate(mm.load_scene("paper-ternary"))
    assert r.optimum_mixture == 20
    # each component has its own optimum, different from the mixture's (Fig. 4)
    assert all(k != 20 for k in r.optimum_components.values())
    # sigma first falls, then rises again as segregation wins (Fig. 4)
    s = r.sigma_mixture
    assert s[20] < s[0] and s[20] < s[-1]
    assert np.all(np.diff(s[:21]) < 0)


def test_reference_agrees_on_the_paper_case():
    scene = mm.load_scene("paper-ternary")
    c = mm.compile_scene(scene)
    ref = reference_run(c.state, c.nu, c.d, 60)
    r = mm.simulate(scene, steps=60, store_states=True)
    np.testing.assert_allclose(r.states, ref, rtol=0, atol=1e-12)
    sig = mm.sigma(ref)
    assert int(np.argmin(mm.sigma_mixture(sig))) == 20
    assert {n: int(k) for n, k in zip(c.names, np.argmin(sig, axis=0))} == r.optimum_components


def test_asymptote_is_segregated_and_stationary():
    r = mm.simulate(mm.load_scene("paper-ternary"), steps=3000, store_states=True)
    last = r.states[-1]
    assert np.abs(r.states[-1] - r.states[-2]).max() < 1e-12  # stationary
    depth = (last * np.arange(7)).sum(axis=1) / last.sum(axis=1)
    assert depth[0] > depth[1] > depth[2]  # fine lowest, coarse highest


def test_paper_experiment_rates_are_V_dt_over_dx():
    s = mm.load_scene("paper-experiment")
    V = {(0, 1): 2.1, (0, 2): 2.95, (1, 2): 1.1}  # cm/min
    dt, dx = s.transition_duration, 1.0  # min, cm
    for (a, b), v in V.items():
        assert abs(s.segregation_rates[a][b] - v * dt / dx) < 1e-12
    r = mm.simulate(s)
    assert r.time[-1] == 10.0 and r.time_unit == "min"
