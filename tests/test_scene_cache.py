"""A scene's arrays are made once per scene object and shared by its runs: the cache must
never change an answer, never let one run change another's scene, and never outlive its
scene."""

from __future__ import annotations

import gc
import json

import numpy as np
import pytest
from hypothesis import given, settings
from strategies import scenes

import markovmix as mm
from markovmix.scene import compile as compile_mod
from markovmix.scene import loaders
from markovmix.scene.compile import _compile, compile_scene


@settings(max_examples=30, deadline=None)
@given(scenes())
def test_the_kept_arrays_are_those_a_fresh_compile_makes(scene):
    kept = compile_scene(scene)
    assert compile_scene(scene) is kept
    fresh = _compile(scene)
    for field in ("nu", "state", "means"):
        assert np.array_equal(getattr(kept, field), getattr(fresh, field))
    assert (kept.d, kept.bound, kept.cell_sum_deviation) == (
        fresh.d,
        fresh.bound,
        fresh.cell_sum_deviation,
    )


def test_a_run_cannot_change_its_scene_for_the_next_run():
    scene = mm.load_scene("paper-ternary")
    first = mm.simulate(scene, backend="numpy")
    c = compile_scene(scene)
    for a in (c.nu, c.state, c.means):
        with pytest.raises(ValueError, match="read-only"):
            a[...] = 0.0
    # what a result holds is its own: writing into it leaves the scene's arrays alone
    first.final_state[...] = 0.0
    first.means[...] = 0.0
    again = mm.simulate(scene, backend="numpy")
    assert np.array_equal(again.sigma, mm.simulate(scene.replace(), backend="numpy").sigma)
    assert np.all(again.means > 0)


def test_a_replaced_scene_is_compiled_anew():
    scene = mm.load_scene("paper-ternary")
    c = compile_scene(scene)
    other = scene.replace(dispersion=0.1)
    assert compile_scene(other) is not c and compile_scene(other).d == 0.1
    assert compile_scene(scene) is c


def test_an_entry_leaves_with_its_scene():
    before = len(compile_mod._COMPILED)
    scene = mm.load_scene("paper-ternary").replace(dispersion=0.15)
    compile_scene(scene)
    assert len(compile_mod._COMPILED) == before + 1
    del scene
    gc.collect()
    assert len(compile_mod._COMPILED) == before


def test_a_physical_scene_is_discretised_once_per_object():
    p = mm.paper_experiment(7)
    chain = loaders.as_scene(p)
    assert loaders.as_scene(p) is chain
    q = mm.paper_experiment(7)
    assert loaders.as_scene(q) is not chain and loaders.as_scene(q) == chain


def test_a_scene_with_a_feed_file_reads_the_file_at_every_run(tmp_path):
    path = tmp_path / "feed.csv"
    path.write_text("transition,fine,middle,coarse\n1,1,0,0\n")
    d = mm.load_scene("paper-ternary").model_dump(exclude_none=True)
    d.update(columns=2, flow={"throughput": 0.5, "feed_file": str(path)})
    scene = mm.Scene.model_validate(d)
    fine = mm.simulate(scene, steps=5, backend="numpy")
    path.write_text("transition,fine,middle,coarse\n1,0,0,1\n")
    coarse = mm.simulate(scene, steps=5, backend="numpy")
    names = list(scene.component_names)
    assert np.all(fine.outflow[-1, names.index("fine")] > coarse.outflow[-1, names.index("fine")])


def test_the_compiled_run_takes_a_scenes_read_only_arrays_without_compiling_again():
    pytest.importorskip("numba")
    from markovmix.engine.backend import load_compiled

    scene = mm.load_scene("paper-ternary")
    c = compile_scene(scene)
    # the run's types from arrays of its own, which are writable
    writable = (np.array(c.state[None]), np.array(c.nu[None]), np.array([c.d]))
    mm.march(*writable, 3, backend="numba")
    cm = load_compiled()
    before = len(cm.run_serial.signatures)
    for s in (scene, scene.replace(dispersion=0.1), mm.paper_experiment(7)):
        assert not compile_scene(loaders.as_scene(s)).nu.flags.writeable
        mm.simulate(s, backend="numba")
    assert len(cm.run_serial.signatures) == before


def test_a_built_in_scene_is_read_once_and_a_file_at_every_load(tmp_path):
    assert mm.load_scene("paper-ternary") is mm.load_scene("paper-ternary")
    path = tmp_path / "s.json"
    d = mm.load_scene("binary").model_dump(exclude_none=True)
    path.write_text(json.dumps(d))
    first = mm.load_scene(path)
    path.write_text(json.dumps({**d, "dispersion": 0.05}))
    assert mm.load_scene(path).dispersion == 0.05 != first.dispersion
