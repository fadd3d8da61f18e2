"""Design over schedules: the inversion search against every candidate schedule simulated
alone, its best scene run again, the greedy search's guarantee, and sweeps of a stage's
fields against simulating each edited scene.

Equalities here are exact (``==``): the search marches the same stages through the same
engine and backend as ``simulate`` does for the scheduled scene, and on either backend a
member's numbers do not depend on the batch it is marched in, so there is no rounding
between the two to allow for."""

from __future__ import annotations

import numpy as np
import pytest
from cli_run import run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from strategies import chains, scene_of, states

import markovmix as mm
from markovmix.errors import MarkovmixError
from markovmix.scene.batch import compile_variants
from markovmix.scene.compile import compile_scene
from markovmix.scene.fields import resolve_field, vary_scene
from markovmix.scene.physical import PhysicalScene
from markovmix.studies.design import inverted_at
from markovmix.studies.inversions import MAX_INVERSIONS, search_inversions
from markovmix.studies.members import PointGroup, build_members, member_message
from markovmix.studies.runner import Reading

BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.slow)]


def scheduled(scene: mm.Scene, schedule: list[dict]) -> mm.Scene:
    """``scene`` with ``schedule`` (its steps left to the schedule)."""
    data = scene.model_dump(exclude_none=True)
    data.pop("steps")
    return mm.Scene.model_validate({**data, "schedule": schedule})


def brute_force(scene, steps: int, backend: str, read, times=()) -> dict:
    """Every schedule that adds one inversion after ``times`` (and ``times`` itself, key
    None), simulated alone: its objective, or None where it leaves the validity region."""
    out = {}
    lo = times[-1] + 1 if times else 0
    for t in [None, *range(lo, steps + 1)]:
        inv = list(times) if t is None else [*times, t]
        x = inverted_at(scene, inv) if inv else scene
        try:
            out[t] = read(mm.simulate(x, backend=backend))
        except mm.ValidityError:
            out[t] = None
    return out


def best_sigma(r: mm.Result) -> float:
    """The design's default objective of a run: sigma at the run's optimum, the first
    transition within the noise level of the least sigma (a curve still falling by less than
    that at the horizon has its optimum before the horizon, not at the least value)."""
    return float(r.sigma_mixture[r.optimum_mixture])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chains(max_n=3, max_m=8, tiny=False), st.integers(0, 14), st.booleans())
def test_one_inversion_is_the_best_of_every_schedule_run_alone(chain, steps, at_time):
    S, nu, d = chain
    scene = scene_of(S, nu, d, steps=steps)
    names = scene.component_names
    if at_time:
        k = steps // 2
        kw, read = dict(objective="time", time=k), (lambda r: float(r.sigma_mixture[k]))
    else:
        kw, read = {}, best_sigma
    res = mm.design(scene, orders=[names], inversions=1, backend="numpy", **kw)
    loaded = res.scenes.loaded(0)
    every = brute_force(loaded, steps, "numpy", read)
    best = min(v for v in every.values() if v is not None)
    row = res.designs[0]
    assert row["objective"] == best
    assert row["objective_without_inversion"] == every[None]
    # an inversion is kept only where it is strictly better than none
    if every[None] == best:
        assert row["inversions"] == []
    else:
        (t,) = row["inversions"]
        assert every[t] == best
    assert read(mm.simulate(res.best_scene, backend=res.backend)) == row["objective"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_a_run_that_leaves_the_validity_region_is_searched_up_to_it(data):
    """Rates beyond the sufficient bound: the base run may fail part way, and the
    inversions before the failure are still tried, each to its own horizon."""
    n = data.draw(st.integers(2, 3))
    m = data.draw(st.integers(2, 6))
    S = data.draw(states(n, m, tiny=False))
    nu = np.triu(
        np.array(data.draw(st.lists(st.floats(0.0, 1.0), min_size=n * n, max_size=n * n))).reshape(
            n, n
        ),
        1,
    )
    d = data.draw(st.floats(0.0, 0.5))
    steps = data.draw(st.integers(0, 12))
    scene = scene_of(S, nu, d, steps=steps)
    members = build_members([PointGroup(scene, 0, [{}])])
    reading = Reading(tuple(scene.component_names), "numpy", "sigma", None, None, None)
    found = search_inversions(
        members,
        inversions=1,
        reading=reading,
        score=lambda r, ex: r["min_mixture"],
        backend="numpy",
    )
    every = brute_force(scene, steps, "numpy", best_sigma)
    valid = [v for v in every.values() if v is not None]
    row = found.outcome.rows[0]
    if not valid:
        assert row["status"] != "ok"
        return
    assert row["status"] == "ok" and row["min_mixture"] == min(valid)
    inv = found.inversions[0]
    assert every[inv[0] if inv else None] == min(valid)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", ["binary", "paper-ternary"])
def test_the_best_scene_runs_again_to_the_reported_numbers(name, backend):
    res = mm.design(name, inversions=1, backend=backend)
    assert res.backend == backend
    best = res.designs[0]
    r = mm.simulate(res.best_scene, backend=res.backend)
    assert float(r.sigma_mixture.min()) == best["objective"] == best["min_mixture"]
    assert r.optimum_mixture == best["optimum"]
    (t,) = best["inversions"]  # both scenes gain by an inversion
    assert [st.model_dump(exclude_none=True) for st in res.best_scene.schedule] == [
        {"steps": t},
        {"invert": True},
        {"steps": res.best_scene.steps - t},
    ]
    assert best["objective"] < best["objective_without_inversion"]
    # the scene file round trip keeps the schedule
    again = mm.load_scene(__import__("json").loads(res.best_scene.to_json()))
    assert float(mm.simulate(again, backend=backend).sigma_mixture.min()) == best["objective"]


def small_physical() -> PhysicalScene:
    return PhysicalScene.model_validate(
        {
            "name": "small-physical",
            "components": [{"name": "fine"}, {"name": "coarse"}],
            "height": 0.1,
            "cells": 8,
            "dispersion_coefficient": 2e-5,
            "segregation_velocities": [[0.0, 2e-3], [0.0, 0.0]],
            "initial_layers": [
                {"component": "fine", "thickness": 0.04},
                {"component": "coarse", "thickness": 0.06},
            ],
            "duration": 30.0,
            "dt": "auto",
        }
    )


def test_a_physical_best_scene_is_a_physical_schedule_that_runs_the_same_transitions():
    base = small_physical()
    res = mm.design(base, orders=[["fine", "coarse"]], inversions=1, backend="numpy")
    best = res.designs[0]
    phys = res.best_scene
    assert isinstance(phys, PhysicalScene)
    chain = base.to_scene()
    (t,) = best["inversions"]
    assert phys.dt == chain.transition_duration
    assert [getattr(s, "duration", None) for s in phys.schedule] == [
        t * phys.dt,
        None,
        (chain.steps - t) * phys.dt,
    ]
    r = mm.simulate(phys.to_scene(), backend="numpy")
    assert float(r.sigma_mixture.min()) == best["objective"]
    assert best["optimum_time"] == pytest.approx(best["optimum"] * phys.dt, rel=1e-15)


def test_two_inversions_are_never_worse_than_one_nor_none_and_each_is_its_best_time():
    scene = mm.load_scene("paper-ternary").replace(steps=120)
    names = scene.component_names
    one = mm.design(scene, orders=[names], inversions=1, backend="numpy").designs[0]
    two = mm.design(scene, orders=[names], inversions=2, backend="numpy")
    row = two.designs[0]
    assert row["objective"] <= one["objective"] <= row["objective_without_inversion"]
    assert row["inversions"][:1] == one["inversions"]  # greedy: the first is kept
    # the second inversion is the exact best after the first, kept only where it improves
    loaded = two.scenes.loaded(0)
    after = brute_force(loaded, scene.steps, "numpy", best_sigma, times=tuple(one["inversions"]))
    best = min(v for v in after.values() if v is not None)
    assert row["objective"] == best
    assert (len(row["inversions"]) == 2) == (best < after[None])
    assert float(mm.simulate(two.best_scene, backend="numpy").sigma_mixture.min()) == best


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chains(min_n=2, max_n=3, max_m=6, tiny=False), st.integers(0, 10), st.integers(2, 4))
def test_more_inversions_never_do_worse(chain, steps, K):
    S, nu, d = chain
    scene = scene_of(S, nu, d, steps=steps)
    names = scene.component_names
    rows = [
        mm.design(scene, orders=[names], inversions=k, backend="numpy").designs[0]
        for k in range(K + 1)
    ]
    values = [r["objective"] for r in rows]
    assert all(b <= a for a, b in zip(values, values[1:]))
    assert all(r["objective_without_inversion"] == values[0] for r in rows)
    for k, r in enumerate(rows):
        inv = r["inversions"]
        assert len(inv) <= k and inv == sorted(set(inv))
        assert inv[: len(rows[k - 1]["inversions"])] == rows[k - 1]["inversions"] if k else True


def test_inversions_with_an_order_search_are_each_orders_own_best():
    scene = mm.load_scene("paper-ternary").replace(steps=25)
    res = mm.design(scene, orders="all", repeats=2, inversions=1, backend="numpy")
    assert len(res.designs) == 12
    for i, row in enumerate(res.designs):
        loaded = res.scenes.loaded(res.ranked[i] // len(res.scenes.grid))
        every = brute_force(loaded, scene.steps, "numpy", best_sigma)
        assert row["objective"] == min(v for v in every.values() if v is not None), row
        x = res.scene_of(i)
        assert float(mm.simulate(x, backend="numpy").sigma_mixture.min()) == row["objective"]
    values = [r["objective"] for r in res.designs]
    assert values == sorted(values)


def test_no_inversions_gives_the_plain_designs():
    plain = mm.design("paper-ternary", backend="numpy")
    zero = mm.design("paper-ternary", inversions=0, backend="numpy")
    for a, b in zip(plain.designs, zero.designs):
        assert b["inversions"] == [] and b["objective_without_inversion"] == b["objective"]
        assert {k: v for k, v in b.items() if k not in a} == {
            "inversions": [],
            "objective_without_inversion": b["objective"],
        }
        assert {k: b[k] for k in a} == a
    assert zero.best_scene.schedule is None


@pytest.mark.parametrize("bad", [-1, 2.5, True, MAX_INVERSIONS + 1, "1"])
def test_a_bad_number_of_inversions_is_refused(bad):
    with pytest.raises(MarkovmixError, match="inversions is"):
        mm.design("binary", inversions=bad)


def test_inversions_need_a_closed_scene_without_a_schedule():
    s = mm.load_scene("binary")
    with pytest.raises(MarkovmixError, match="has a schedule of its own"):
        mm.design(scheduled(s, [{"steps": 5}, {"invert": True}, {"steps": 5}]), inversions=1)
    with pytest.raises(MarkovmixError, match="the scene has 2 columns"):
        mm.design(s.replace(columns=2), inversions=1)
    with pytest.raises(MarkovmixError, match="sweeps and designs run closed vessels"):
        mm.sweep(s.replace(columns=2), {"dispersion": [0.1]})
    with pytest.raises(MarkovmixError, match="more than the 50000"):
        mm.design(s.replace(steps=60_000), inversions=1)


@pytest.mark.parametrize("value", ["-1", "2.5", "51", "many"])
def test_the_command_line_refuses_a_bad_inversions_value(value):
    rc, out, err = run_cli(["design", "binary", f"--inversions={value}"])
    assert rc == 2 and out == ""
    first = err.splitlines()[0]
    assert "--inversions" in first and value.lstrip("-") in first and "from 0 to 50" in first


def test_the_command_line_searches_inversions(tmp_path):
    out = tmp_path / "best.json"
    rc, _, err = run_cli(
        ["design", "binary", "--inversions", "1", "--backend", "numpy", "--scene-output", out, "-q"]
    )
    assert rc == 0, err
    best = mm.load_scene(out)
    direct = mm.design("binary", inversions=1, backend="numpy")
    assert best == direct.best_scene


def test_a_design_of_a_scheduled_scene_runs_its_schedule():
    s = mm.load_scene("binary")
    sch = scheduled(s, [{"steps": 5}, {"invert": True}, {"steps": s.steps - 5}])
    res = mm.design(sch, orders=[["fine", "coarse"]], backend="numpy")
    r = mm.simulate(res.best_scene, backend="numpy")
    assert res.designs[0]["objective"] == float(r.sigma_mixture.min())
    # the schedule matters here: without it the optimum is elsewhere
    assert res.designs[0]["objective"] != float(mm.simulate(s).sigma_mixture.min())


def ternary_schedule() -> mm.Scene:
    s = mm.load_scene("paper-ternary").replace(steps=60)
    return scheduled(
        s,
        [{"steps": 10, "dispersion": 0.3}, {"invert": True}, {"steps": 50, "dispersion": 0.05}],
    )


@pytest.mark.parametrize(
    "vary",
    [
        {"schedule[0].dispersion": [0.1, 0.3, 0.7], "schedule[2].dispersion": [0.02, 0.2]},
        {"schedule[2].segregation_rates[fine][middle]": [0.0, 0.05, -1.0], "dispersion": [0.2]},
        {"schedule[0].steps": [0, 7, 30], "schedule[2].dispersion": [0.05, 0.1]},
    ],
)
@pytest.mark.parametrize("substeps", [1, "auto"])
def test_a_stage_sweep_is_each_edited_scene_simulated(vary, substeps):
    base = ternary_schedule()
    res = mm.sweep(base, vary, backend="numpy", substeps=substeps)
    names = list(vary)
    assert len(res.rows) == np.prod([len(v) for v in vary.values()])
    for row in res.rows:
        point = {k: row[k] for k in names}
        try:
            scene = vary_scene(base, point)
        except ValidationError as exc:  # the row gives the scene's own message
            assert row["status"] == member_message(exc)
            continue
        r = mm.simulate(scene, backend="numpy", substeps=substeps)
        assert row["status"] == "ok"
        assert row["min_mixture"] == float(r.sigma_mixture.min())
        assert row["optimum_mixture"] == r.optimum_mixture


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-0.1, 0.6), min_size=1, max_size=4),
    st.lists(st.floats(-0.1, 0.3), min_size=1, max_size=4),
)
def test_compile_variants_of_stage_fields_is_compile_scene_of_each(ds, rates):
    base = ternary_schedule()
    P = min(len(ds), len(rates))
    values = {
        "schedule[0].dispersion": np.array(ds[:P]),
        "schedule[2].segregation_rates[0][2]": np.array(rates[:P]),
        "dispersion": np.array(ds[:P][::-1]),
    }
    v = compile_variants(base, values)
    for i in range(P):
        point = {k: float(x[i]) for k, x in values.items()}
        try:
            want = compile_scene(vary_scene(base, point))
        except ValidationError as exc:
            assert not v.ok[i] and v.message(i) == mm.format_validation_error(exc, "scene")
            continue
        got = v.member(i)
        assert got.d == want.d and np.array_equal(got.nu, want.nu) and got.bound == want.bound
        for a, b in zip(got.schedule, want.schedule):
            assert (a.kind, a.start, a.steps, a.d, a.bound) == (
                b.kind,
                b.start,
                b.steps,
                b.d,
                b.bound,
            )
            assert (a.nu is None) == (b.nu is None)
            assert a.nu is None or np.array_equal(a.nu, b.nu)


def test_a_stage_field_that_is_not_one_is_refused_by_its_place():
    base = ternary_schedule()
    for name, message in [
        ("schedule[1].dispersion", r"schedule\[1\] is an inversion"),
        ("schedule[3].dispersion", r"index \[3\] is out of range; give 0 to 2"),
        ("schedule[0].feed", "a stage may vary dispersion"),
        ("schedule[0].segregation_rates[0]", "a stage may vary dispersion"),
    ]:
        with pytest.raises(MarkovmixError, match=message):
            resolve_field(base, name)
        with pytest.raises(MarkovmixError, match=message):
            mm.sweep(base, {name: [0.1]})
    with pytest.raises(MarkovmixError, match="the scene has no schedule"):
        mm.sweep("binary", {"schedule[0].dispersion": [0.1]})
    rc, out, err = run_cli(["sweep", "binary", "--vary", "schedule[0].dispersion=0.1,0.2"])
    assert rc == 2 and out == "" and "the scene has no schedule" in err.splitlines()[0]
