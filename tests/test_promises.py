"""What the Python API promises a hostile caller: bounded work, no silent acceptance, a
:class:`~markovmix.errors.MarkovmixError` (never a raw exception) for a bad argument,
results that travel between processes, and draws that weigh every value alike.

Each test is a reproduction of a way the promise was once broken.
"""

from __future__ import annotations

import json
import pickle
from collections import Counter
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from cli_run import run_cli as _cli
from hypothesis import given, settings
from hypothesis import strategies as st

import markovmix as mm
from markovmix.io import limits
from markovmix.scene.spec import NAME_SEPARATORS, name_problem
from markovmix.studies import uncertainty
from markovmix.studies.points import MAX_MEMBERS

# -- bounded work ------------------------------------------------------------------


def test_predict_refuses_more_draws_than_a_sweep_has_members(monkeypatch):
    # 10^9 draws once ran on to 17 GB resident; now refused before a point is drawn
    monkeypatch.setattr(uncertainty, "_sobol", lambda *a: pytest.fail("drew points"))
    for samples in (10**9, MAX_MEMBERS + 1):
        with pytest.raises(mm.MarkovmixError, match=f"more than {MAX_MEMBERS}; give fewer"):
            mm.predict("binary", ranges={"dispersion": (0.1, 0.2)}, samples=samples)


def test_the_memory_of_a_study_on_a_pool_counts_every_chunk_at_once(monkeypatch):
    scene = mm.load_scene("binary")
    n, m = len(scene.components), scene.cells
    one = limits.run_bytes(scene.steps, n, m, batch=2)
    # room for two chunks of 2 members, not for the four a pool of 4 runs at once
    monkeypatch.setattr(limits, "available_memory", lambda: 2 * one)
    monkeypatch.setattr(limits, "SMALL_BYTES", 0)
    vary = {"dispersion": [0.1, 0.12, 0.14, 0.16, 0.18, 0.2, 0.22, 0.24]}
    here = mm.sweep(scene, vary=vary, chunk=2, backend="numpy")
    assert all(here.ok)
    with ThreadPoolExecutor(4) as pool, pytest.raises(mm.MarkovmixError) as exc:
        mm.sweep(scene, vary=vary, chunk=2, executor=pool, backend="numpy")
    assert "4 chunks at once (one per worker)" in str(exc.value)
    assert "fewer --workers" in str(exc.value)
    with ThreadPoolExecutor(2) as pool:  # two at once fit
        assert mm.sweep(scene, vary=vary, chunk=2, executor=pool, backend="numpy") == here


# -- silent acceptance -------------------------------------------------------------


def test_predict_refuses_a_fit_of_another_scene(tmp_path):
    from markovmix.fitting.chain import fit
    from markovmix.fitting.data import load_measurements

    scene = mm.load_scene("binary")
    r = mm.simulate(scene.replace(dispersion=0.15), steps=20, store_states=True)
    lines = ["step,component,cell,fraction"] + [
        f"{k},{name},{j + 1},{float(r.states[k, a, j])!r}"
        for k in (5, 20)
        for a, name in enumerate(r.components)
        for j in range(scene.cells)
    ]
    (tmp_path / "d.csv").write_text("\n".join(lines) + "\n")
    f = fit(scene, load_measurements(tmp_path / "d.csv", scene), ["dispersion"])
    kw = {"fit": f, "samples": 8, "backend": "numpy"}
    # the fit's own scene, given or not, and the scene that was fitted: the same draws
    ref = mm.predict(**kw)
    assert mm.predict(scene, **kw).table == ref.table == mm.predict(f.scene, **kw).table
    with pytest.raises(mm.MarkovmixError, match=r"components \['fine', 'coarse'\], not of"):
        mm.predict("paper-ternary", **kw)
    other = mm.Scene.model_validate(
        {**scene.model_dump(exclude_none=True), "steps": scene.steps + 5}
    )
    with pytest.raises(mm.MarkovmixError, match="differs from fit.scene in steps"):
        mm.predict(other, **kw)


def test_steady_continuous_refuses_substeps_auto_as_it_refuses_a_number(tmp_path):
    for n in ("auto", "3"):
        rc, out, err = _cli(
            [
                "steady",
                "binary",
                "--model",
                "continuous",
                "--substeps",
                n,
                "--output",
                tmp_path / "s.json",
            ]
        )
        assert rc == 2 and out == "" and len(err.splitlines()) == 1, err
        assert f"substeps is {n!r}" in err or f"substeps is {n}" in err
        assert "with model 'continuous'" in err
        assert not (tmp_path / "s.json").exists()
    with pytest.raises(mm.MarkovmixError, match="with model 'continuous'"):
        mm.solve_steady("binary", model="continuous", substeps="auto")
    # the chain takes "auto": as many as the validity bound needs, as simulate does
    auto = mm.solve_steady("paper-ternary", substeps="auto")
    assert auto.substeps >= 1
    assert np.array_equal(
        auto.state, mm.solve_steady("paper-ternary", substeps=auto.substeps).state
    )


# -- raw exceptions ----------------------------------------------------------------

S = "binary"
V = {"dispersion": [0.1]}

# each: a call a user may make, and the argument its error must name
BAD_CALLS = [
    (lambda: mm.sweep(S, vary={"dispersion": (0.1, 0.2)}, samples=3, seed=-5), "seed"),
    (lambda: mm.sweep(S, vary={"dispersion": (0.1, 0.2)}, samples=3, seed=1.5), "seed"),
    (lambda: mm.sweep(S, vary={"dispersion": (0.1, 0.2)}, samples=3, seed="x"), "seed"),
    (lambda: mm.sweep(S, vary=[("dispersion", [0.1])]), "vary"),
    (lambda: mm.sweep(S, vary={1: [0.1]}), "vary"),
    (lambda: mm.sweep(S, vary=V, executor="threads"), "executor"),
    (lambda: mm.sweep(S, vary=V, progress=5), "progress"),
    (lambda: mm.design(S, repeats=2.5), "repeats"),
    (lambda: mm.design(S, progress=5), "progress"),
    (lambda: mm.design(S, executor="threads"), "executor"),
    (lambda: mm.simulate(S, progress=5), "progress"),
    (lambda: mm.simulate(S, store_states="no"), "store_states"),
    (lambda: mm.simulate_batch([S, S], progress=5), "progress"),
    (lambda: mm.predict(S, ranges={"dispersion": (0.1, 0.2)}, seed=-1), "seed"),
    (lambda: mm.predict(S, ranges={"dispersion": (0.1, 0.2)}, progress=5), "progress"),
    (lambda: mm.predict(S, ranges={"dispersion": (0.1, 0.2)}, executor="threads"), "executor"),
    (lambda: mm.predict(S, ranges={"steps": (3.2, 3.8)}, samples=4), "steps"),
]


@pytest.mark.parametrize(
    "call, name", BAD_CALLS, ids=[f"{i}-{c[1]}" for i, c in enumerate(BAD_CALLS)]
)
def test_bad_arguments_are_markovmix_errors_naming_the_argument(call, name):
    with pytest.raises(mm.MarkovmixError) as exc:
        call()
    assert name in str(exc.value) and "\n" not in str(exc.value)


# -- results travel ----------------------------------------------------------------


def _results():
    """One of every kind of result the package gives."""
    scene = mm.load_scene("binary")
    mixer = mm.Scene.model_validate(
        {
            **scene.model_dump(exclude_none=True),
            "columns": 3,
            "flow": {"throughput": 0.3, "feed": {"fine": 0.5, "coarse": 0.5}},
        }
    )
    return {
        "run": mm.simulate(scene, steps=5),
        "batch": mm.simulate_batch([scene, scene.replace(dispersion=0.1)], steps=5),
        "steady": mm.solve_steady(scene),
        "sweep": mm.sweep(scene, vary={"dispersion": [0.1, 0.2]}),
        "design": mm.design(scene, repeats=[1, 2]),
        "predict": mm.predict(scene, ranges={"dispersion": (0.1, 0.2)}, samples=4),
        "rtd": mm.rtd(mixer, steps=20),
        "continuous": mm.solve_continuous(mm.paper_experiment(), t_eval=[0.0, 1.0]),
        "convergence": mm.convergence_study(levels=(7, 14, 28), times=(1.0,), backend="numpy"),
    }


def test_every_kind_of_result_pickles_and_comes_back_equal():
    results = _results()
    kinds = {type(r).__name__ for r in results.values()}
    assert len(kinds) == len(results)
    for name, r in results.items():
        again = pickle.loads(pickle.dumps(r))
        assert type(again) is type(r), name
        assert again.to_dict() == r.to_dict(), name
        assert again.summary() == r.summary(), name


def test_every_result_kind_is_in_the_pickle_test():
    # a new kind of result must be added to _results above
    from markovmix.results.base import ResultBase

    def subclasses(c):
        for s in c.__subclasses__():
            yield s
            yield from subclasses(s)

    concrete = {c.__name__ for c in subclasses(ResultBase) if not c.__name__.endswith("Base")}
    covered = {type(r).__name__ for r in _results().values()}
    fits = {n for n in concrete if "Fit" in n}  # fits are pickled in the fitting tests
    assert concrete - fits - covered == set()


# -- draws weigh every value alike -------------------------------------------------


def test_predict_draws_a_whole_number_field_uniformly_among_its_values():
    # rounding uniform draws on [20, 22] once gave 20 and 22 a quarter each and 21 a half
    p = mm.predict("binary", ranges={"steps": (20, 22)}, samples=300, backend="numpy")
    counts = Counter(int(row["steps"]) for row in p.table.rows)
    assert sorted(counts) == [20, 21, 22]
    # quasi-random points fill each third of [0, 1) within a few points of 100 (the
    # independent draws of a sweep would scatter by about +-8)
    assert all(abs(c - 100) <= 3 for c in counts.values()), counts


# -- names every option can carry ---------------------------------------------------


def _named(names: list[str]) -> dict:
    n = len(names)
    return {
        "components": [{"name": x} for x in names],
        "segregation_rates": [[0.2 if b == a + 1 else 0.0 for b in range(n)] for a in range(n)],
        "dispersion": 0.1,
        "initial_state": [[1.0 if a == j % n else 0.0 for j in range(4)] for a in range(n)],
        "steps": 20,
    }


@pytest.mark.parametrize("name", ["a;b", "a=b", "a,b", "x[1]", "x]", "2", "-3", " a"])
def test_a_name_no_option_could_carry_is_refused_with_a_fix_that_differs(name, tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(_named([name, "coarse"])))
    rc, _, err = _cli(["validate", path])
    assert rc == 2 and "Traceback" not in err, err
    assert repr(name) in err
    fix = err.rsplit("such as", 1)[-1]
    assert repr(name) not in fix and name.strip() not in fix.split("'")[1::2], err


NAME_CHARS = st.characters(
    blacklist_categories=("Cs", "Cc", "Zl", "Zp"), blacklist_characters=NAME_SEPARATORS
)


@settings(max_examples=15, deadline=None)
@given(
    st.lists(
        st.text(NAME_CHARS, min_size=1, max_size=8).filter(lambda s: name_problem(s) is None),
        min_size=2,
        max_size=2,
        unique=True,
    )
)
def test_every_name_a_scene_takes_can_be_given_in_every_option(tmp_path_factory, names):
    tmp = tmp_path_factory.mktemp("names")
    (tmp / "s.json").write_text(json.dumps(_named(names), ensure_ascii=False))
    a, b = names
    # joined to their options, as a value that begins with "-" must be (a name may)
    rc, out, err = _cli(
        ["sweep", tmp / "s.json", f"--vary=segregation_rates[{a}][{b}]=0.1,0.2"]
        + [f"--spec={a}=0.5,{b}=0.5", "--backend", "numpy"]
    )
    assert rc == 0, err
    rc, out, err = _cli(
        ["design", tmp / "s.json", f"--orders={a},{b};{b},{a}", "-q", "--backend", "numpy"]
        + ["--output", tmp / "d.json"]
    )
    assert rc == 0, err
    # given apart, such a value is refused with the form that works
    if a.startswith("-"):
        rc, out, err = _cli(["sweep", tmp / "s.json", "--spec", f"{a}=0.5"])
        assert rc == 2 and "--option=VALUE" in err, err


def test_a_name_that_begins_with_a_dash_is_given_joined_to_its_option(tmp_path):
    (tmp_path / "s.json").write_text(json.dumps(_named(["-", ":"]), ensure_ascii=False))
    argv = ["sweep", tmp_path / "s.json", "--vary", "dispersion=0.1,0.2", "--backend", "numpy"]
    rc, out, err = _cli([*argv, "--spec", "-=0.5,:=0.5"])
    assert rc == 2 and "a value that begins with '-' is given joined: --option=VALUE" in err
    rc, out, err = _cli([*argv, "--spec=-=0.5,:=0.5"])
    assert rc == 0, err


def test_orders_in_python_are_lists_of_names_never_text_split_into_characters():
    with pytest.raises(mm.MarkovmixError) as exc:
        mm.design("paper-ternary", orders=["fine,middle,coarse"])
    assert "'fine,middle,coarse' is not an order" in str(exc.value)
    with pytest.raises(mm.MarkovmixError, match="text such as 'a,b;b,a' is for the command"):
        mm.design("paper-ternary", orders="fine,middle,coarse")


# -- scene files: one value per key, a byte order mark is fine ------------------------


def _twice(head: str) -> str:
    """The binary scene as JSON text, with ``head`` (one more key) put first."""
    return "{" + head + ", " + mm.load_scene("binary").to_json().lstrip()[1:]


@pytest.mark.parametrize(
    "doc, key",
    [
        (_twice('"dispersion": 0.45'), '"dispersion"'),
        (
            _twice('"flow": {"throughput": 0.3, "throughput": 0.5}, "columns": 2'),
            '"throughput"',
        ),
    ],
)
def test_a_key_given_twice_is_refused_not_resolved_by_the_last(tmp_path, doc, key):
    path = tmp_path / "s.json"
    path.write_text(doc)
    rc, _, err = _cli(["validate", path])
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert f"the key {key} appears more than once" in err
    with pytest.raises(mm.MarkovmixError, match="appears more than once"):
        mm.load_scene(path)


def test_a_scene_file_with_a_byte_order_mark_loads_as_without(tmp_path):
    text = mm.load_scene("binary").to_json()
    path = tmp_path / "bom.json"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert mm.load_scene(path) == mm.load_scene("binary")
    rc, _, err = _cli(["validate", path])
    assert rc == 0, err


def test_rtd_refuses_a_throughput_whose_default_run_is_beyond_any_run():
    scene = mm.load_scene("binary")
    for f in (1e-9, 5e-324):
        mixer = mm.Scene.model_validate(
            {
                **scene.model_dump(exclude_none=True),
                "columns": 3,
                "flow": {"throughput": f, "feed": {"fine": 0.5, "coarse": 0.5}},
            }
        )
        with pytest.raises(mm.MarkovmixError, match="flow.throughput: 20 w / f = .* give a larger"):
            mm.rtd(mixer)
