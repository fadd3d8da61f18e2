"""Fits converged in the grid (``cells="auto"``): Richardson's extrapolation against closed
forms, the rule that widens the intervals, and the test the whole change is for: on data
from a fine continuum, with a truly zero rate among the free parameters, the reported D
and its interval contain the truth."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from markovmix.errors import FitError
from markovmix.fitting.physical import fit_physical
from markovmix.fitting.refine import (
    SAFETY_CONFIRMED,
    SAFETY_UNCONFIRMED,
    confirmed,
    extrapolate,
    formal_order,
    observed_order,
    settled,
    widen,
)
from markovmix.fitting.synthetic import synthesize_physical
from markovmix.scene.physical import Layer, PhysicalScene
from markovmix.scene.spec import Component

D_TRUE = 1.5
V01 = "segregation_velocities[fine][middle]"


def ternary(cells: int = 10, D: float = D_TRUE, V01_: float = 0.0) -> PhysicalScene:
    """A 10 cm bed of fine over middle over coarse; fine sinks into coarse (2 cm/min) and
    middle into coarse (1 cm/min), but not fine into middle: V[fine][middle] = 0, where
    the proportional rule's model jumps."""
    return PhysicalScene(
        name="ternary",
        components=[Component(name=n) for n in ("fine", "middle", "coarse")],
        height=10.0,
        cells=cells,
        dispersion_coefficient=D,
        segregation_velocities=[[0.0, V01_, 2.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]],
        initial_layers=[
            Layer(component="fine", thickness=2.0),
            Layer(component="middle", thickness=3.0),
            Layer(component="coarse", thickness=5.0),
        ],
        duration=3.0,
        time_unit="min",
        length_unit="cm",
    )


# -- Richardson's extrapolation against closed forms -----------------------------------


@pytest.mark.parametrize("p", [1, 2])
def test_an_exact_power_law_is_extrapolated_to_its_limit(p):
    # theta(h) = theta* + c h^p at h = 1, 1/2, 1/4: the formal order removes it exactly
    theta = [1.5 - 0.4 * h**p for h in (1.0, 0.5, 0.25)]
    ext = extrapolate(theta, 1e-3, p)
    assert ext["value"] == pytest.approx(1.5, abs=1e-15)
    assert ext["observed"] == pytest.approx(p, abs=1e-12) and ext["confirmed"]
    # e = 1.25 |theta_3 - theta_2| / (2^p - 1) = 1.25 * 0.4 * 0.25^p (the correction itself)
    assert ext["error"] == pytest.approx(SAFETY_CONFIRMED * 0.4 * 0.25**p, rel=1e-12)


def test_the_observed_order_of_two_terms_is_their_closed_form():
    # theta(h) = c1 h + c2 h^2: (theta_2 - theta_1) / (theta_3 - theta_2)
    # = (c1 / 2 + 3 c2 / 4) / (c1 / 4 + 3 c2 / 16)
    c1, c2 = 0.3, 0.8
    theta = [c1 * h + c2 * h**2 for h in (1.0, 0.5, 0.25)]
    ratio = (c1 / 2 + 3 * c2 / 4) / (c1 / 4 + 3 * c2 / 16)
    assert observed_order(theta) == pytest.approx(math.log2(ratio), rel=1e-12)


def test_a_change_of_sign_confirms_no_order():
    # estimates that turn (outside the asymptotic range): no order, safety factor 3
    theta = [1.41, 1.40, 1.44]
    assert observed_order(theta) is None
    assert not confirmed(theta, 1.0, 1)  # even a change far below the standard error
    ext = extrapolate(theta, 1.0, 1)
    assert ext["error"] == pytest.approx(SAFETY_UNCONFIRMED * 0.04, rel=1e-12)
    # moving one way (order 3.3, not 1) by less than the standard error: converged within
    # the noise; by more, not confirmed
    assert confirmed([1.00, 1.40, 1.44], 0.05, 1) and not confirmed([1.00, 1.40, 1.44], 0.03, 1)
    # an order of 2.3 is not the upwind scheme's 1 (0.5 p is the tolerance), but is muscl's
    theta = [1.0 - 0.5 * h**2.3 for h in (1.0, 0.5, 0.25)]
    assert not confirmed(theta, 1e-6, 1) and confirmed(theta, 1e-6, 2)
    est = np.array([theta, theta]).T
    assert not settled(est, np.full((3, 2), 1e-6), 1) and settled(est, np.full((3, 2), 1e-6), 2)
    assert not settled(est[:2], np.full((2, 2), 1.0), 2)  # two levels never settle


def test_the_interval_is_moved_and_widened_in_quadrature():
    # [1.40 - 0.06, 1.40 + 0.08] at the finest level, extrapolated to 1.45 with e = 0.03
    lo, hi = widen(1.40, (1.34, 1.48), 1.45, 0.03, (0.0, 5.0))
    assert lo == pytest.approx(1.45 - math.hypot(0.06, 0.03), rel=1e-12)
    assert hi == pytest.approx(1.45 + math.hypot(0.08, 0.03), rel=1e-12)
    assert widen(0.05, (0.0, 0.1), 0.02, 0.04, (0.0, 1.0))[0] == 0.0  # clipped to the box
    assert all(math.isnan(v) for v in widen(1.0, (math.nan, math.nan), 1.1, 0.1, (0, 5)))


def test_the_formal_orders_are_the_schemes():
    assert formal_order("chain", "upwind") == 1
    assert formal_order("continuous", "upwind") == 1
    assert formal_order("continuous", "muscl") == 2


# -- the fit on data from a fine continuum ------------------------------------------------


@pytest.fixture(scope="module")
def continuum_data():
    """Hidden truth: the second-order (muscl) continuum at 40 cells, D = 1.5, V[fine][middle]
    = 0, photographed at 1, 2 and 3 min as the 10 layers of 1 cm, noise sd 0.02."""
    return synthesize_physical(
        ternary(), [1.0, 2.0, 3.0], sd=0.02, seed=1, model="continuous", scheme="muscl", cells=40
    )


def _fit(data, cells, **kw):
    start = ternary(D=1.0, V01_=0.5)
    return fit_physical(
        [(start, data)],
        ["dispersion_coefficient", V01],
        cells=cells,
        bounds={V01: (0.0, 2.0)},
        n_samples=0,
        **kw,
    )


def test_on_data_from_a_fine_continuum_the_interval_of_d_contains_the_truth(continuum_data):
    r = _fit(continuum_data, "auto")
    lo, hi = r.intervals["dispersion_coefficient"]
    assert lo < D_TRUE < hi, (r.parameters, r.intervals, r.discretization)
    la, lb = r.linear_intervals["dispersion_coefficient"]
    assert la < D_TRUE < lb
    # the truly zero velocity is held at 0 at every level (the fit with it free ends at 0+)
    assert r.fixed == ("segregation_velocities[0][1]",)
    dz = r.discretization
    assert dz["cells"] == [10, 20, 40] and dz["held"] == ["segregation_velocities[0][1]"]
    est = dz["estimates"]["dispersion_coefficient"]
    # the estimates rise towards the truth as the numerical diffusion (about V dx / 2)
    # falls with dx, at about the chain's order 1 (measured: 1.15, 1.30, 1.39; order 0.67)
    assert est[0] < est[1] < est[2] < D_TRUE
    assert 0.5 <= dz["order"]["observed"]["dispersion_coefficient"] <= 1.5
    assert r.parameters["dispersion_coefficient"] == dz["extrapolated"]["dispersion_coefficient"]
    assert r.status == "ok"
    assert (
        r.summary().splitlines()[0].startswith("physical fit (chain model, cells auto: 10, 20, 40)")
    )
    d = r.to_dict()
    json.dumps(d, allow_nan=False)
    assert set(d["discretization"]) >= {"cells", "estimates", "extrapolated", "error", "order"}
    assert d["discretization"]["order"]["formal"] == 1
    # the fitted scene carries the extrapolated value at the finest cells
    assert r.scene.cells == 40
    assert r.scene.dispersion_coefficient == r.parameters["dispersion_coefficient"]


def test_at_the_scenes_own_cells_the_interval_misses_the_truth(continuum_data):
    # the teeth of the test above: one resolution, the noise's interval only
    r = _fit(continuum_data, None)
    lo, hi = r.intervals["dispersion_coefficient"]
    assert hi < D_TRUE, r.intervals
    assert r.discretization is None and r.to_dict()["discretization"] is None


def test_cells_auto_refuses_other_words_and_the_chain_refuses_muscl(continuum_data):
    with pytest.raises(
        FitError, match="cells is 'many'; give a whole number of cells >= 1, or 'auto'"
    ):
        _fit(continuum_data, "many")
    for bad in (0, 2.5, True):
        with pytest.raises(FitError, match=f"cells is {bad!r}; give .* >= 1, or 'auto'"):
            _fit(continuum_data, bad)
    with pytest.raises(FitError, match="scheme 'muscl' is a scheme of the continuous model"):
        _fit(continuum_data, None, scheme="muscl")
    with pytest.raises(FitError, match="scheme is 'weno'"):
        _fit(continuum_data, None, model="continuous", scheme="weno")


def test_a_finer_level_that_cannot_be_fitted_ends_the_refinement_with_a_note(
    continuum_data, monkeypatch
):
    # the levels x1, x2, x4 do not settle, and the level x8 is refused: the fit keeps the
    # three it has (it used to ask for x8 again, forever) and says why it stopped
    import markovmix.fitting.physical as physical

    search, asked = physical._search, []

    def refusing(*args, factor=1, **kw):
        asked.append(factor)
        if factor == 8:
            raise FitError("the level is refused")
        return search(*args, factor=factor, **kw)

    monkeypatch.setattr(physical, "_search", refusing)
    monkeypatch.setattr(physical, "settled", lambda *a: False)
    r = _fit(continuum_data, "auto", intervals=False)
    assert asked.count(8) == 1 and r.discretization["cells"] == [10, 20, 40]
    assert any(
        "stopped before the level at x8 the cells: the level is refused" in n for n in r.notes
    )
    # a level of the three always fitted that fails is the fit's error
    monkeypatch.setattr(physical, "_search", lambda *a, factor=1, **kw: refusing(*a, factor=8))
    with pytest.raises(FitError, match="cells 'auto', the level at x1 the cells: the level is"):
        _fit(continuum_data, "auto", intervals=False)


# -- the command line ------------------------------------------------------------------


def test_the_command_line_fits_with_cells_auto_and_refuses_what_does_not_go(
    tmp_path, capsys, continuum_data
):
    from markovmix import cli

    (tmp_path / "bed.json").write_text(ternary(D=1.0, V01_=0.5).to_json())
    continuum_data.write_csv(tmp_path / "d.csv")
    base = ["fit", str(tmp_path / "bed.json"), str(tmp_path / "d.csv")]
    free = ["--free", "dispersion_coefficient", "--free", V01, "--bound", f"{V01}=0,2"]
    out = tmp_path / "f.json"
    rc = cli.main(base + free + ["--cells", "auto", "--output", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "cells auto: 10, 20, 40" in cap.out and "discretization: cells 10, 20, 40" in cap.out
    got = json.loads(out.read_text())
    lo, hi = got["intervals"]["dispersion_coefficient"]
    assert lo < D_TRUE < hi and got["fixed"] == ["segregation_velocities[0][1]"]
    assert got["discretization"]["cells"] == [10, 20, 40]
    for argv, text in (
        (free + ["--cells", "many"], "'many' is not a whole number; give a number of cells"),
        (free + ["--scheme", "muscl"], "--scheme muscl is a scheme of the continuous model"),
        (["--free", "dispersion", "--scheme", "upwind"], "--scheme applies to physical fits"),
    ):
        try:
            rc = cli.main(base + argv + ["--output", str(tmp_path / "no.json")])
        except SystemExit as exc:  # argparse's own usage errors
            rc = exc.code
        err = capsys.readouterr().err
        assert rc == 2 and text in err, err
        assert "Traceback" not in err and not (tmp_path / "no.json").exists()
