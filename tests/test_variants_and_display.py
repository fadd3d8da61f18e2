"""Safe variants of scenes, and short, notebook-friendly representations."""

import numpy as np
import pytest
from pydantic import ValidationError

import markovmix as mm
from markovmix.scene.physical import paper_experiment


def test_replace_validates_where_model_copy_does_not():
    scene = mm.load_scene("paper-ternary")
    variant = scene.replace(dispersion=0.1)
    assert variant.dispersion == 0.1 and variant.components == scene.components
    assert scene.dispersion == 0.2  # the original is untouched
    # model_copy would take -0.1 and run to NaN; replace refuses it, naming the field
    with pytest.raises(ValidationError, match="dispersion"):
        scene.replace(dispersion=-0.1)
    with pytest.raises(ValidationError, match="segregation_rates"):
        scene.replace(segregation_rates=[[0, 0, 0], [0.2, 0, 0], [0, 0, 0]])
    with pytest.raises(ValidationError, match="Extra inputs"):
        scene.replace(dispersoin=0.1)  # a typo is an error, not a silent no-op
    again = mm.simulate(scene.replace(name="again"), steps=30)
    np.testing.assert_array_equal(again.sigma, mm.simulate(scene, steps=30).sigma)


def test_replace_on_a_physical_scene():
    p = paper_experiment()
    finer = p.replace(cells=14, dt="auto")
    assert finer.cells == 14 and finer.to_scene().cells == 14 and p.cells == 7
    with pytest.raises(ValidationError, match="height"):
        p.replace(height=-1.0)
    with pytest.raises(ValidationError, match="does not divide duration"):
        p.replace(dt=0.03)


def test_short_reprs():
    scene = mm.load_scene("paper-ternary")
    assert repr(scene) == (
        "Scene('paper-ternary', components=['fine', 'middle', 'coarse'], "
        "cells=7, dispersion=0.2, steps=300)"
    )
    r = mm.simulate(scene)
    assert repr(r) == (
        "<Result 'paper-ternary': 3 components, 7 cells, 300 transitions, optimum 20>"
    )
    assert len(repr(paper_experiment(cells=700, dt="auto"))) < 200
    assert repr(r.measure("rsd")).startswith("Quality(measure='rsd', optimum={'mixture': 14")


def test_html_for_notebooks():
    scene = mm.load_scene("paper-experiment")
    h = scene._repr_html_()
    assert "<table>" in h and "fine, middle, coarse" in h and "0.1 min" in h and "7 cm" in h
    r = mm.simulate(scene, steps=10)
    h = r._repr_html_()
    assert "scene paper-experiment: 3 components, 7 cells, 10 transitions" in h
    assert "<td>whole mixture</td><td>10 transitions (1 min)</td>" in h
    assert "still improving at the end of the run: run longer" in h
    q = r.measure("intensity", spec={"fine": 0.5})
    assert "spec on intensity (fine &lt;= 0.5)" in q._repr_html_()
    assert "&lt;b&gt;" in paper_experiment().replace(name="<b>")._repr_html_()  # escaped
