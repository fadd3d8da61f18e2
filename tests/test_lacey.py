"""Lacey's random-mixture variance from what a sample holds: Stange's formula, its
reductions (one particle size, two components), a Monte Carlo of random samples, and the
forms ``particles`` takes in Python and on the command line."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from cli_run import run_cli

import markovmix as mm
from markovmix.measures.lacey import Sample, particle_counts, random_variance


def test_one_particle_size_gives_the_textbook_variance():
    p = np.array([0.2, 0.3, 0.5])
    np.testing.assert_allclose(random_variance(p, 400.0), p * (1 - p) / 400, rtol=1e-14)
    np.testing.assert_allclose(random_variance(p, np.full(3, 400.0)), p * (1 - p) / 400, rtol=1e-14)


def test_two_components_give_poole_taylor_and_wall():
    # Poole et al. (1964): sr^2 = p q (p v_q + q v_p) / V, in the counts n = V / v
    p, q, n_p, n_q = 0.3, 0.7, 5000.0, 80.0
    poole = p * q * (p / n_q + q / n_p)
    sr = random_variance(np.array([p, q]), np.array([n_p, n_q]))
    np.testing.assert_allclose(sr, [poole, poole], rtol=1e-14)


def test_stange_against_a_monte_carlo_of_random_samples():
    # random samples of a mixture of particles of three sizes: the number of particles of
    # each kind in a sample of n particles is multinomial with the number fractions x_b
    # (proportional to p_b / v_b); the variance of the volume fraction over many samples
    # is Stange's, with V the mean sample volume (delta method, error O(1/n) relative)
    rng = np.random.default_rng(5)
    p = np.array([0.15, 0.35, 0.5])
    v = np.array([1.0, 8.0, 27.0])  # particle volumes: diameters 1, 2, 3
    x = (p / v) / (p / v).sum()
    n, draws = 3000, 40_000
    counts = rng.multinomial(n, x, size=draws)
    vol = counts * v
    frac = vol / vol.sum(axis=1, keepdims=True)
    V = n * float(x @ v)
    expected = random_variance(p, V / v)
    # the sample variance of 40 000 draws has a relative sd near sqrt(2 / 40 000) = 0.7 %;
    # 4 % is over five of them, and above the O(1/n) = 0.03 % of the delta method
    np.testing.assert_allclose(frac.var(axis=0), expected, rtol=0.04)


@pytest.fixture(scope="module")
def binary():
    return mm.simulate(mm.load_scene("binary"))


def test_equal_counts_per_component_are_the_one_number(binary):
    one = binary.measure("lacey", particles=250)
    each = binary.measure("lacey", particles={"fine": 250, "coarse": 250})
    # the two paths compute 1 - 1/n and 1 - sr^2/s0^2: equal up to a few ulps
    np.testing.assert_allclose(each.values, one.values, rtol=1e-13)
    np.testing.assert_allclose(each.mixture, one.mixture, rtol=1e-13)
    assert each.optimum == one.optimum


def test_lacey_index_by_hand_with_per_component_counts(binary):
    counts = {"fine": 5000.0, "coarse": 80.0}
    q = binary.measure("lacey", particles=counts)
    p = binary.mean_fractions
    s0 = p * (1 - p)
    sr = random_variance(p, np.array(list(counts.values())))
    k = 11
    sig2 = binary.sigma[k] ** 2
    np.testing.assert_allclose(q.values[k], (s0 - sig2) / (s0 - sr), rtol=1e-12)
    np.testing.assert_allclose(
        q.mixture[k], (s0.sum() - sig2.sum()) / (s0.sum() - sr.sum()), rtol=1e-12
    )
    assert q.to_dict()["particles"] == counts


def test_a_sample_by_volume_or_by_mass(binary):
    d = {"fine": 0.05, "coarse": 0.2}
    s = Sample(diameter=d, volume=2.0)
    n = particle_counts(s, binary.components, binary.mean_fractions)
    np.testing.assert_allclose(n, [2.0 / (math.pi * 0.05**3 / 6), 2.0 / (math.pi * 0.2**3 / 6)])
    rho = {"fine": 2.5, "coarse": 4.0}
    m = Sample(diameter=d, mass=3.0, density=rho)
    p = binary.mean_fractions
    V = 3.0 / (p[0] * 2.5 + p[1] * 4.0)  # the solid volume of that mass at these fractions
    np.testing.assert_allclose(
        particle_counts(m, binary.components, p), V / (np.pi * np.array([0.05, 0.2]) ** 3 / 6)
    )
    q = binary.measure("lacey", particles=m)
    assert q.to_dict()["sample"] == {"diameter": d, "mass": 3.0, "density": rho}
    by_counts = binary.measure("lacey", particles=dict(zip(binary.components, q.counts)))
    np.testing.assert_array_equal(q.mixture, by_counts.mixture)


@pytest.mark.parametrize(
    "particles, message",
    [
        ({"fine": 100}, "no value for \\['coarse'\\]"),
        ({"fine": 100, "coarse": 100, "sand": 3}, "unknown component"),
        ({"fine": 100, "coarse": 1}, "particles of coarse is 1;"),
        ("many", "particles is 'many'"),
    ],
)
def test_bad_particles_are_refused_by_name(binary, particles, message):
    with pytest.raises(mm.MarkovmixError, match=message):
        binary.measure("lacey", particles=particles)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(diameter={"fine": 0.05, "coarse": 0.2}), "needs its volume or its mass"),
        (dict(diameter={"fine": 0.05}, volume=1.0, mass=1.0), "needs its volume or its mass"),
        (dict(diameter={"fine": -1.0}, volume=1.0), "diameter of fine is -1.0"),
        (dict(diameter={"fine": 0.05}, mass=1.0), "needs the particle density"),
        (dict(diameter={"fine": 0.05}, volume=1.0, density={"fine": 2}), "needs no density"),
    ],
)
def test_bad_samples_are_refused(kwargs, message):
    with pytest.raises(mm.MarkovmixError, match=message):
        Sample(**kwargs)


def test_a_sample_smaller_than_a_particle_is_refused(binary):
    tiny = Sample(diameter={"fine": 0.05, "coarse": 0.2}, volume=1e-4)
    with pytest.raises(mm.MarkovmixError, match="must hold more than one of each"):
        binary.measure("lacey", particles=tiny)


def test_a_study_takes_one_number_and_says_so():
    with pytest.raises(mm.MarkovmixError, match="a study takes the particles per cell as one"):
        mm.sweep(
            "binary",
            vary={"dispersion": [0.1]},
            measure="lacey",
            particles={"fine": 10, "coarse": 10},
        )


def test_cli_particles_per_component_and_a_sample(tmp_path):
    out = tmp_path / "a.json"
    argv = ["run", "binary", "--measure", "lacey", "-q", "--output", out]
    rc, _, err = run_cli([*argv, "--particles", "fine=5000,coarse=80"])
    assert rc == 0, err
    data = json.loads(out.read_text())
    assert data["particles"] == {"fine": 5000.0, "coarse": 80.0}
    want = mm.simulate("binary").measure("lacey", particles={"fine": 5000, "coarse": 80})
    assert data["measure_mixture"] == want.mixture.tolist()
    rc, _, err = run_cli(
        [
            *argv,
            "--particle-diameter",
            "fine=0.05,coarse=0.2",
            "--sample-mass",
            "3",
            "--particle-density",
            "fine=2.5,coarse=4",
        ]
    )
    assert rc == 0, err
    data = json.loads(out.read_text())
    assert data["sample"] == {
        "diameter": {"fine": 0.05, "coarse": 0.2},
        "mass": 3.0,
        "density": {"fine": 2.5, "coarse": 4.0},
    }


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--particles", "fine=100"], "no value for ['coarse']"),
        (["--sample-volume", "1"], "add --particle-diameter"),
        (
            ["--particles", "5", "--particle-diameter", "fine=1,coarse=1", "--sample-volume", "9"],
            "not both",
        ),
        (
            ["--particle-diameter", "fine=0.05,coarse=0.2", "--sample-volume", "1e-5"],
            "must hold more than one of each",
        ),
        (
            [
                "--particle-diameter",
                "fine=0.05,coarse=0.2",
                "--sample-volume",
                "1",
                "--particle-density",
                "fine=2,coarse=2",
            ],
            "with --sample-volume drop it",
        ),
    ],
)
def test_cli_bad_particle_options_exit_2_and_write_nothing(tmp_path, extra, message):
    out = tmp_path / "a.json"
    rc, _, err = run_cli(["run", "binary", "--measure", "lacey", "--output", out, *extra])
    assert rc == 2 and message in err and "Traceback" not in err
    assert not out.exists()
    rc, _, err = run_cli(["run", "binary", "--output", out, *extra[:2]])
    assert rc == 2 and "only with --measure lacey" in err
