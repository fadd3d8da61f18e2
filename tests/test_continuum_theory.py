"""The continuous model against the exact solutions of the segregation-diffusion equation.

For two components (``S`` the fraction of the sinking one, ``z`` depth from the top) the
continuous model is a finite-volume form of

    dS/dt + dq/dz = 0,    q = -D dS/dz + V S (1 - S),    q = 0 at z = 0 and z = H

(Dolgunin & Ukolov 1995; Gray & Thornton 2005; Gray & Chugunov 2006). Two exact
solutions serve as oracles, both as exact cell averages:

- the steady state, a logistic profile ``S = 1 / (1 + exp(-(z - z0) V / D))`` whose
  position ``z0`` is fixed by the volume of the sinking component;
- the time-dependent solution from sharp layers, by the Cole-Hopf transformation
  (Gray & Chugunov 2006): ``S = 1/2 + (D / V) phi_z / phi`` with ``phi`` a decaying heat
  equation with end values fixed in time, summed as a sine series.

The chain, the continuous model with either scheme and both exchange rules (the same
equation for two components) are checked against them. The bed of the tests: ``H = 10``,
the rising component 3 on top, ``D = 1``, ``V = 2``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.optimize import brentq

from markovmix.scene.physical import PhysicalScene, paper_experiment
from markovmix.solvers.continuous import muscl_faces, solve_continuous
from markovmix.solvers.steady import solve_steady

H, D, V, TOP = 10.0, 1.0, 2.0, 3.0


def bed(m: int, rule: str = "proportional", duration: float = 1.0) -> PhysicalScene:
    return PhysicalScene(
        components=[{"name": "coarse"}, {"name": "fine"}],
        height=H,
        cells=m,
        dispersion_coefficient=D,
        segregation_velocities=[[0, V], [0, 0]],
        initial_layers=[["fine", TOP], ["coarse", H - TOP]],
        duration=duration,
        rule=rule,
    )


def logistic_cell_averages(m: int) -> np.ndarray:
    """Cell averages of ``1 / (1 + exp(-lam (z - z0)))``, ``lam = V / D``; its antiderivative
    is ``log(1 + exp(lam (z - z0))) / lam`` and ``z0`` puts ``H - TOP`` of it in the bed."""
    lam = V / D

    def F(z, z0):
        return np.logaddexp(0.0, lam * (z - z0)) / lam

    z0 = brentq(lambda z0: F(H, z0) - F(0.0, z0) - (H - TOP), -H, 2 * H, xtol=1e-14)
    z = np.linspace(0.0, H, m + 1)
    return (F(z[1:], z0) - F(z[:-1], z0)) / (H / m)


def cole_hopf_cell_averages(m: int, t: float, terms: int = 200) -> np.ndarray:
    """Exact cell averages at time ``t`` from the rising component on top of the sinking
    one (interface at depth ``TOP``), no flux through either end.

    ``w = V (1 - 2 S)`` solves Burgers' equation ``w_t + w w_z = D w_zz`` and
    ``w = -2 D theta_z / theta`` with ``theta_t = D theta_zz``. No flux,
    ``V S (1 - S) = D S_z``, becomes ``theta_zz = k^2 theta`` at the ends (``k = V / 2D``),
    so ``phi = exp(-D k^2 t) theta`` solves ``phi_t = D phi_zz - D k^2 phi`` with ``phi_t = 0``
    at the ends: ``phi = A e^{kz} + B e^{-kz} + sum_n b_n exp(-(D k^2 + D (n pi / H)^2) t)
    sin(n pi z / H)``, the steady part through the initial end values and ``b_n`` the sine
    coefficients of the rest of ``phi(z, 0) = exp(-(1 / 2D) int_0^z w(z', 0) dz')``, which
    is ``e^{-kz}`` above the interface and ``e^{k (z - 2 TOP)}`` below. Then
    ``S = 1/2 + (D / V) (log phi)_z``, whose cell average needs ``phi`` at the faces only.
    """
    k = V / (2 * D)
    pieces = [(0.0, TOP, 1.0, -k), (TOP, H, np.exp(-2 * k * TOP), k)]  # c e^{r z} on [a, b]
    A, B = np.linalg.solve(
        [[1.0, 1.0], [np.exp(k * H), np.exp(-k * H)]], [1.0, np.exp(k * (H - 2 * TOP))]
    )
    kn = np.arange(1, terms + 1) * np.pi / H

    def sine_integral(c, r, a, b):  # int_a^b c e^{r z} sin(kn z) dz
        def F(z):
            return (
                c * np.exp(r * z) * (r * np.sin(kn * z) - kn * np.cos(kn * z)) / (r * r + kn * kn)
            )

        return F(b) - F(a)

    bn = sum(
        sine_integral(c, r, a, b) - sine_integral(A, k, a, b) - sine_integral(B, -k, a, b)
        for a, b, c, r in pieces
    ) * (2 / H)
    z = np.linspace(0.0, H, m + 1)
    decay = np.exp(-D * (k * k + kn * kn) * t)
    phi = A * np.exp(k * z) + B * np.exp(-k * z) + np.sin(np.outer(z, kn)) @ (bn * decay)
    return 0.5 + (D / V) * np.diff(np.log(phi)) / (H / m)


def orders(errors):
    e = np.asarray(errors)
    return np.log2(e[:-1] / e[1:])


LEVELS = (10, 20, 40, 80, 160, 320)


def steady_errors(scheme: str, rule: str = "proportional") -> np.ndarray:
    return np.array(
        [
            np.abs(
                solve_steady(bed(m, rule), model="continuous", scheme=scheme).state[0]
                - logistic_cell_averages(m)
            ).max()
            for m in LEVELS
        ]
    )


def test_the_oracles_agree_with_each_other_and_keep_the_volume():
    for t in (0.1, 0.5, 2.0):
        X = cole_hopf_cell_averages(40, t)
        assert X.sum() * (H / 40) == pytest.approx(H - TOP, abs=1e-12)  # no-flux ends
        # the series has converged: 200 terms against 800 (at t = 0 it would not: the
        # kink of phi at the interface makes b_n ~ 1/n^2)
        np.testing.assert_allclose(X, cole_hopf_cell_averages(40, t, terms=800), atol=1e-13)
    # at small t the layers themselves away from the interface, which has smoothed over
    # about sqrt(D t) = 0.1: 0.053 of a cell has crossed it (the two cells still sum to 1;
    # at t = 0.01 the 200th term has decayed by exp(-39))
    X = cole_hopf_cell_averages(10, 0.01)
    np.testing.assert_allclose(np.delete(X, [2, 3]), [0, 0] + [1] * 6, atol=1e-12)
    assert X[2] + X[3] == pytest.approx(1.0, abs=1e-12) and 0.04 < X[2] < 0.07
    # the slowest mode decays at D (k^2 + (pi/H)^2) = 1.1: 1e-9 of it is left at t = 20
    np.testing.assert_allclose(
        cole_hopf_cell_averages(40, 20.0), logistic_cell_averages(40), atol=1e-8
    )


def test_upwind_steady_state_converges_at_first_order_to_the_logistic_profile():
    e = steady_errors("upwind")
    # an independent script measured 0.112, 0.077, 0.047, 0.026, 0.013, 0.0069
    np.testing.assert_allclose(e, [0.1117, 0.07748, 0.04672, 0.02556, 0.01342, 0.006886], rtol=2e-3)
    p = orders(e)  # measured 0.53, 0.73, 0.87, 0.93, 0.96: first order, pre-asymptotic at first
    assert np.all(np.diff(p) > 0) and 0.95 < p[-1] < 1.05


def test_muscl_steady_state_converges_at_second_order_to_the_logistic_profile():
    e = steady_errors("muscl")
    p = orders(e)  # measured 1.77, 2.19, 2.20, 2.12, 2.07
    assert np.all(p[1:] >= 1.8) and p[0] > 1.7
    assert e[2] < 2e-3 and e[-1] < 3e-5  # measured 1.9e-3 at 40 cells, 2.3e-5 at 320
    # the pairwise rule is the same equation for two components
    np.testing.assert_allclose(steady_errors("muscl", "pairwise"), e, rtol=1e-9)


@pytest.mark.parametrize(
    "scheme, levels, low, high",
    [
        ("upwind", (40, 80, 160, 320), 0.84, 1.02),  # measured 0.85, 0.92, 0.96
        ("muscl", (20, 40, 80, 160, 320), 1.75, 2.25),  # measured 1.93, 2.13, 1.92, 1.80
    ],
)
def test_time_dependent_solution_converges_at_the_scheme_order(scheme, levels, low, high):
    errors = []
    for m in levels:
        r = solve_continuous(
            bed(m, duration=2.0),
            t_eval=np.array([0.0, 0.5, 2.0]),
            scheme=scheme,
            rtol=1e-10,
            atol=1e-12,
        )
        errors.append(
            max(
                np.abs(r.states[i, 0] - cole_hopf_cell_averages(m, t)).max()
                for i, t in ((1, 0.5), (2, 2.0))
            )
        )
    p = orders(errors)
    assert np.all(p >= low) and np.all(p <= high), p


def test_muscl_keeps_cells_full_volumes_and_bounds_on_the_ternary_experiment():
    for rule in ("proportional", "pairwise"):
        sc = paper_experiment(14).replace(rule=rule)
        r = solve_continuous(
            sc, scheme="muscl", t_eval=np.linspace(0, 10, 41), rtol=1e-8, atol=1e-11
        )
        X = r.states
        np.testing.assert_allclose(X.sum(axis=1), 1.0, atol=1e-13)  # full: exactly, by the flux
        np.testing.assert_allclose(
            X.sum(axis=2), np.broadcast_to(X[0].sum(axis=1), X.shape[:2]), atol=1e-10
        )
        # in [0, 1] to the solver's absolute tolerance (no new extrema from the faces)
        assert X.min() > -1e-10 and X.max() < 1 + 1e-10


@given(st.lists(st.floats(0.0, 1.0), min_size=3, max_size=30))
def test_muscl_faces_lie_between_neighbouring_cells(values):
    S = np.array(values)[None]
    up, low = muscl_faces(S)
    lo = np.minimum(S[0, :-1], S[0, 1:]) - 1e-15
    hi = np.maximum(S[0, :-1], S[0, 1:]) + 1e-15
    for f in (up[0], low[0]):
        assert np.all(f >= lo) and np.all(f <= hi)


def test_muscl_is_exact_on_linear_profiles_inside():
    S = np.linspace(0.1, 0.9, 9)[None]
    up, low = muscl_faces(S)
    mid = 0.5 * (S[0, :-1] + S[0, 1:])
    # interior faces: both sides reconstruct the face value of the line
    np.testing.assert_allclose(up[0, 1:], mid[1:], atol=1e-15)
    np.testing.assert_allclose(low[0, :-1], mid[:-1], atol=1e-15)


@pytest.mark.parametrize("rule", ["proportional", "pairwise"])
def test_the_chain_converges_to_the_exact_solution_at_first_order(backend, rule):
    # the chain itself at d = D dt / dx^2 = 0.25 on every level (dt ~ dx^2): measured
    # errors 0.092, 0.069, 0.042, 0.023, 0.012 at 10 .. 160 cells, orders 0.41, 0.71,
    # 0.85, 0.92 (the same for both rules: for two components they are one transition)
    import markovmix as mm

    errors = []
    for m in (20, 40, 80, 160):
        dt = 0.25 * (H / m) ** 2 / D
        sc = bed(m, rule=rule, duration=2.0).replace(dt=dt).to_scene()
        k = [round(0.5 / dt), round(2.0 / dt)]
        X = mm.simulate(sc, store_states=True, backend=backend).states
        errors.append(
            max(
                np.abs(X[kk, 0] - cole_hopf_cell_averages(m, t)).max()
                for kk, t in zip(k, (0.5, 2.0))
            )
        )
    p = orders(errors)
    assert np.all(np.diff(p) > 0) and 0.88 < p[-1] < 1.02, p
    assert errors[-1] < 0.013
