"""The validity region: the sufficient bound, the run-time checks, errors and substeps.

See docs/numerics.md for the derivation. In short, for every full state:

- matrices: ``v_a <= max_b nu[a, b]``, so ``2 d + max_{a,b} nu[a, b] <= 1`` keeps
  every stay probability ``P_a[j, j] >= 0``;
- fill: the void lifted from cell ``j+1`` is ``F[j] <= sum_{b in E} S[b, j+1] max_a nu[a, b]``
  and cell ``j+1`` keeps at least ``S[b, j+1] (1 - 2 d - max_c nu[b, c])`` of each ``b``,
  so ``2 d + max_c nu[b, c] + max_a nu[a, b] <= 1`` for every displaceable ``b``
  lets the fill take the void without a negative fraction.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import chains, rates, scene_of

from markovmix import ValidityError, simulate, validity_bound
from markovmix.cli import app as cli
from markovmix.engine.kernel import NEG_TOL, displaceable, step
from markovmix.engine.march import march, resolve_substeps
from markovmix.engine.reference import reference_step


def kstep(S, nu, d, check=True):
    """One checked kernel step of a single scene."""
    E = displaceable(nu).astype(float)[:, None]
    return step(S, nu, np.array([[d]]), E, check)


def pure_cells(n: int, m: int):
    """Every state whose cells each hold one component only: the vertices of the state space."""
    for idx in itertools.product(range(n), repeat=m):
        S = np.zeros((n, m))
        S[list(idx), np.arange(m)] = 1.0
        yield S


def issue_bound(nu, d):
    """The bound written in issue 5: ``2d + max_a sum_b nu[a][b]``."""
    return 2 * d + np.asarray(nu).sum(axis=1).max()


# -- the bound itself --------------------------------------------------------------


def test_bound_is_the_max_of_the_matrix_and_fill_conditions():
    nu = np.array([[0, 0.2, 0.3], [0, 0, 0.1], [0, 0, 0]])
    d = 0.2
    matrices = 2 * d + nu.max()
    fill_middle = 2 * d + nu[1].max() + nu[:, 1].max()
    fill_coarse = 2 * d + nu[2].max() + nu[:, 2].max()
    assert float(validity_bound(nu, d)) == max(matrices, fill_middle, fill_coarse)
    # a component nothing sinks into is not displaceable and has no fill condition
    nu2 = np.array([[0, 0, 0.3], [0, 0, 0.6], [0, 0, 0]])
    assert float(validity_bound(nu2, 0.1)) == pytest.approx(0.2 + 0.6)


def test_bound_is_homogeneous_so_auto_substeps_are_enough():
    nu = np.array([[0, 0.9, 0.4], [0, 0, 0.7], [0, 0, 0]])
    for d in (0.0, 0.3, 0.5):
        b = float(validity_bound(nu, d))
        n = resolve_substeps(b, "auto")
        assert float(validity_bound(nu / n, d / n)) <= 1.0 + 1e-15
        assert n == 1 or float(validity_bound(nu / (n - 1), d / (n - 1))) > 1.0


@settings(max_examples=40)
@given(st.integers(2, 4), st.floats(0.0, 0.5), st.data())
def test_bound_holds_on_every_pure_cell_state(n, d, data):
    """At the boundary (bound == 1) no vertex of the state space leaves [0, 1]:
    pure cells maximise every term of the derivation."""
    nu = data.draw(rates(n, d, at_boundary=True))
    assert float(validity_bound(nu, d)) <= 1.0
    for S in pure_cells(n, 3 if n > 3 else 4):
        out, bad = kstep(S, nu, d)
        assert bad is None
        assert out.min() >= -1e-15 and out.max() <= 1 + 1e-15


@given(chains(max_n=6, max_m=12), st.integers(1, 8))
def test_scenes_inside_the_bound_never_trip_the_check(chain, steps):
    S, nu, d = chain
    assert float(validity_bound(nu, d)) <= 1.0
    for _ in range(steps):
        S, bad = kstep(S, nu, d)
        assert bad is None
        assert S.min() >= -1e-15
    # and the array loop with the check forced on runs through
    march(S[None], nu[None], np.array([d]), steps, check=True)


def test_issue_bound_alone_is_not_sufficient_for_the_fill():
    """``2d + max_a sum_b nu[a][b] <= 1`` keeps the matrices valid but not the fill."""
    nu = np.array([[0, 0.8, 0], [0, 0, 0.8], [0, 0, 0]])
    d = 0.0
    S = np.eye(3)  # fine over middle over coarse, one cell each
    assert issue_bound(nu, d) <= 1.0
    assert float(validity_bound(nu, d)) > 1.0
    ref = reference_step(S, nu, d)
    assert ref.min() < -0.1  # the paper's own equations give a negative fraction
    out, bad = kstep(S, nu, d)
    np.testing.assert_allclose(out, ref, atol=1e-15)
    assert bad is not None and bad.what == "fill"
    assert (bad.cell, bad.component) == (1, 1)  # the middle component of cell 1
    # the value is what the fill leaves of that component before the cell is refilled from
    # below: its stage-1 content 1 - nu12 minus the void nu01 lifted out of it
    assert bad.value == pytest.approx((1 - 0.8) - 0.8)


def test_matrix_part_uses_the_max_not_the_row_sum():
    """2d + max nu = 1 with row sums above 1 - 2d: valid, as the derivation says."""
    nu = np.array([[0, 0.6, 0.6], [0, 0, 0], [0, 0, 0]])
    d = 0.2
    assert issue_bound(nu, d) > 1.0
    assert float(validity_bound(nu, d)) == pytest.approx(1.0)
    for S in pure_cells(3, 4):
        out, bad = kstep(S, nu, d)
        assert bad is None and out.min() >= -1e-15


def test_the_bound_is_sharp_for_the_matrices():
    """Just outside 2d + nu = 1 a stay probability of the paper's binary case goes negative."""
    eps = 1e-6
    nu = np.array([[0, 0.3 + eps], [0, 0]])
    d = 0.35
    S = np.array([[1, 1, 0], [0, 0, 1]], dtype=float)
    _, bad = kstep(S, nu, d)
    assert bad is not None and bad.what == "diagonal"
    assert (bad.cell, bad.component) == (1, 0)
    assert bad.value == pytest.approx(1 - 2 * d - nu[0, 1], abs=1e-15)


def test_outside_the_bound_only_real_violations_stop_a_run():
    """The bound is sufficient, not necessary: outside it the run-time check decides."""
    nu = np.array([[0, 0.8, 0], [0, 0, 0.8], [0, 0, 0]])
    S = np.array([[0, 0, 0, 0], [0, 0, 0, 0], [1, 1, 1, 1]], dtype=float)  # all coarse
    sc = scene_of(S, nu, 0.0, steps=5)
    r = simulate(sc)  # nothing to sink into, nothing to fill: valid throughout
    np.testing.assert_array_equal(r.final_state, S)


# -- outside the bound: the error, and substeps ------------------------------------


def binary_outside(d=0.5, v=0.3, m=7):
    S = np.zeros((2, m))
    S[0, :3] = 1
    S[1, 3:] = 1
    nu = np.array([[0, v], [0, 0]])
    return scene_of(S, nu, d, steps=20, names=["fine", "coarse"])


def test_outside_the_bound_is_an_error_naming_where_and_the_fix():
    sc = binary_outside()
    with pytest.raises(ValidityError) as exc:
        simulate(sc)
    e = exc.value
    # cell index 2 (cell 3 from the top) is the last fine cell, above coarse: stay
    # probability 1 - d - (d + v); messages number cells from 1
    assert (e.transition, e.cell, e.component) == (1, 2, 0)
    assert e.value == pytest.approx(1 - 2 * 0.5 - 0.3)
    msg = str(e)
    for part in (
        "transition 1",
        "cell 3 (1 = top)",
        "component 0 (fine)",
        f"{e.value:.3g}",
        "substeps='auto'",
        "--substeps auto",
        "smaller transition duration",
    ):
        assert part in msg


def test_fill_violation_is_an_error_naming_the_component():
    nu = np.array([[0, 0.8, 0], [0, 0, 0.8], [0, 0, 0]])
    sc = scene_of(np.eye(3), nu, 0.0, names=["fine", "middle", "coarse"])
    with pytest.raises(ValidityError) as exc:
        simulate(sc)
    e = exc.value
    assert (e.transition, e.cell, e.component) == (1, 1, 1)
    assert "component 1 (middle)" in str(e) and "fill" in str(e)
    assert e.value < -NEG_TOL


def test_substeps_auto_runs_and_says_so():
    sc = binary_outside()
    bound = float(validity_bound(np.array(sc.segregation_rates), sc.dispersion))
    r = simulate(sc, substeps="auto")
    assert r.substeps == math.ceil(bound) == 2
    assert any("2 substeps per transition" in n for n in r.notes)
    assert r.to_dict()["substeps"] == 2
    assert "substeps" in r.summary()
    X = r.final_state
    assert X.min() >= -1e-15
    np.testing.assert_allclose(X.sum(axis=0), 1.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(
        X.sum(axis=1), np.array(sc.initial_state).sum(axis=1), rtol=0, atol=1e-13
    )


def test_substeps_are_the_scene_with_d_and_nu_divided():
    sc = binary_outside(d=0.3, v=0.3)  # inside: 0.9
    r2 = simulate(sc, substeps=2, steps=5)
    S = np.array(sc.initial_state)
    nu = np.array(sc.segregation_rates)
    for _ in range(10):
        S = reference_step(S, nu / 2, 0.3 / 2)
    np.testing.assert_allclose(r2.final_state, S, rtol=0, atol=1e-13)
    assert r2.substeps == 2 and r2.steps == 5


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True, None, "many"])
def test_bad_substeps_are_markovmix_errors(bad):
    from markovmix import MarkovmixError

    with pytest.raises(MarkovmixError, match="substeps"):
        simulate(binary_outside(d=0.2), substeps=bad)


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def test_cli_outside_the_bound_exit_2_and_nothing_written(tmp_path):
    path = tmp_path / "outside.json"
    path.write_text(binary_outside().to_json())
    out = tmp_path / "result.json"
    rc, stdout, err = _cli(["run", path, "--output", out])
    assert rc == 2
    assert "Traceback" not in err
    assert err.count("\n") == 1  # one problem, one line
    for part in (
        "transition 1",
        "cell 3 (1 = top)",
        "component 0 (fine)",
        "-0.3",
        "--substeps auto",
    ):
        assert part in err
    assert not out.exists() and stdout == ""
    out.write_text("keep me")
    assert _cli(["run", path, "--output", out])[0] == 2
    assert out.read_text() == "keep me"


def test_cli_substeps_auto_runs_and_records_them(tmp_path):
    path = tmp_path / "outside.json"
    path.write_text(binary_outside().to_json())
    out = tmp_path / "result.json"
    rc, stdout, err = _cli(["run", path, "--substeps", "auto", "--output", out])
    assert rc == 0, err
    assert "2 substeps per transition" in stdout
    data = json.loads(out.read_text())
    assert data["substeps"] == 2
    assert any("substeps" in n for n in data["notes"])
