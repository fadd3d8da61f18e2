"""Exports (.json, .csv, .npz, pandas, xarray), atomic writes, the progress bar and
the CLI options that drive them (--output, --quiet)."""

from __future__ import annotations

import csv
import io
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import markovmix.io.progress as progress_mod
import markovmix.results.export as export
from markovmix import MarkovmixError, Scene, load_scene, simulate
from markovmix.cli import main
from markovmix.io.progress import ProgressBar
from markovmix.results.export import sigma_csv_path, write_result


@pytest.fixture(scope="module")
def ternary():
    return simulate(load_scene("paper-ternary"), steps=40, store_states=True)


@pytest.fixture(scope="module")
def timed():
    return simulate(load_scene("paper-experiment"), steps=25, store_states=True)


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


# -- CSV -------------------------------------------------------------------------


def test_csv_state_table_is_tidy_and_round_trips_exactly(tmp_path, ternary):
    out = tmp_path / "run.csv"
    written = write_result(out, ternary)
    assert written == [out, tmp_path / "run.sigma.csv"]
    header, rows = _read_csv(out)
    assert header == ["step", "component", "cell", "fraction"]
    K, N, m = ternary.states.shape
    assert len(rows) == K * N * m
    back = np.full((K, N, m), np.nan)
    names = list(ternary.components)
    for step, comp, cell, frac in rows:
        back[int(step), names.index(comp), int(cell) - 1] = float(frac)
    np.testing.assert_array_equal(back, ternary.states)  # repr floats: bit-exact
    # cells are numbered 1..m from the top: the fine component starts in cell 1 only
    first = [r for r in rows if r[0] == "0" and r[1] == "fine"]
    assert [(r[2], float(r[3])) for r in first] == [
        (str(j), 1.0 if j == 1 else 0.0) for j in range(1, m + 1)
    ]


def test_csv_sigma_table_beside_it(tmp_path, ternary, timed):
    write_result(tmp_path / "a.csv", ternary)
    header, rows = _read_csv(tmp_path / "a.sigma.csv")
    assert header == ["step", "fine", "middle", "coarse", "mixture"]
    arr = np.array(rows, dtype=float)
    np.testing.assert_array_equal(arr[:, 0], np.arange(ternary.steps + 1))
    np.testing.assert_array_equal(arr[:, 1:4], ternary.sigma)
    np.testing.assert_array_equal(arr[:, 4], ternary.sigma_mixture)
    assert int(arr[np.argmin(arr[:, 4]), 0]) == ternary.optimum_mixture

    # with a transition duration the physical time is the last column
    write_result(tmp_path / "b.csv", timed)
    header, rows = _read_csv(tmp_path / "b.sigma.csv")
    assert header == ["step", "fine", "middle", "coarse", "mixture", "time"]
    arr = np.array(rows, dtype=float)
    np.testing.assert_array_equal(arr[:, -1], timed.time)
    np.testing.assert_allclose(arr[:, -1], arr[:, 0] * 0.1, rtol=1e-15)
    # the state table carries the time too, under the same name, after the step
    header, rows = _read_csv(tmp_path / "b.csv")
    assert header == ["step", "time", "component", "cell", "depth", "fraction"]
    assert [float(r[1]) for r in rows[::21]] == list(timed.time)


def test_sigma_csv_path():
    assert sigma_csv_path("out/run.csv") == Path("out/run.sigma.csv")
    assert sigma_csv_path("x.CSV") == Path("x.sigma.CSV")


def test_csv_needs_states(tmp_path):
    r = simulate(load_scene("binary"), steps=5)
    with pytest.raises(MarkovmixError, match="store_states=True"):
        write_result(tmp_path / "x.csv", r)
    assert list(tmp_path.iterdir()) == []


def _scene_named(names: list[str]) -> Scene:
    return Scene.model_validate(
        {
            "name": "clash",
            "components": [{"name": n} for n in names],
            "segregation_rates": [[0, 0.2], [0, 0]],
            "dispersion": 0.1,
            "initial_state": [[1, 0, 0], [0, 1, 1]],
            "steps": 10,
        }
    )


def test_component_name_clashing_with_a_sigma_column(tmp_path, capsys):
    scene = _scene_named(["fine", "mixture"])
    r = simulate(scene, store_states=True)
    with pytest.raises(MarkovmixError, match=r"\['mixture'\] clash"):
        write_result(tmp_path / "x.csv", r)
    f = tmp_path / "clash.json"
    f.write_text(scene.to_json())
    assert main(["run", str(f), "--output", str(tmp_path / "y.csv")]) == 2
    assert "clash" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clash.json"]


def test_component_name_with_a_quote_is_quoted(tmp_path):
    r = simulate(_scene_named(['fine "A"', "coarse"]), store_states=True)
    write_result(tmp_path / "q.csv", r)
    _, rows = _read_csv(tmp_path / "q.csv")
    assert {row[1] for row in rows} == {'fine "A"', "coarse"}
    assert _read_csv(tmp_path / "q.sigma.csv")[0] == ["step", 'fine "A"', "coarse", "mixture"]


# -- NPZ and JSON ----------------------------------------------------------------


def test_npz_arrays_load_without_pickle(tmp_path, timed):
    write_result(tmp_path / "r.npz", timed)
    with np.load(tmp_path / "r.npz", allow_pickle=False) as z:
        assert list(z["components"]) == ["fine", "middle", "coarse"]
        assert str(z["scene"]) == "paper-experiment" and str(z["time_unit"]) == "min"
        np.testing.assert_array_equal(z["sigma"], timed.sigma)
        np.testing.assert_array_equal(z["sigma_mixture"], timed.sigma_mixture)
        np.testing.assert_array_equal(z["states"], timed.states)
        np.testing.assert_array_equal(z["final_state"], timed.final_state)
        np.testing.assert_array_equal(z["time"], timed.time)
        assert int(z["optimum_mixture"]) == timed.optimum_mixture == 20
        assert list(z["optimum_components"]) == list(timed.optimum_components.values())
        assert int(z["steps"]) == 25


def test_npz_without_states_or_time(tmp_path):
    r = simulate(load_scene("binary"), steps=7)
    write_result(tmp_path / "r.npz", r)
    with np.load(tmp_path / "r.npz", allow_pickle=False) as z:
        assert "states" not in z and "time" not in z
        assert z["sigma"].shape == (8, 2)


def test_json_keeps_the_run_keys(tmp_path, ternary):
    write_result(tmp_path / "r.json", ternary)
    data = json.loads((tmp_path / "r.json").read_text())
    assert data == json.loads(json.dumps(ternary.to_dict()))
    assert data["optimum"]["mixture"] == ternary.optimum_mixture


# -- atomic: a failed write leaves the good file as it was --------------------------


def _boom(*args, **kwargs):
    raise OSError(28, "No space left on device")


def test_failed_csv_write_keeps_both_old_files(tmp_path, ternary, monkeypatch):
    out = tmp_path / "r.csv"
    write_result(out, ternary)
    good = out.read_bytes(), sigma_csv_path(out).read_bytes()

    def half_then_fail(f, result):  # some of the table is written, then the disk is full
        f.write("step,component,cell,fraction\n0,fine,1,")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(export, "_write_states_csv", half_then_fail)
    short = simulate(load_scene("paper-ternary"), steps=3, store_states=True)
    with pytest.raises(OSError):
        write_result(out, short)
    assert (out.read_bytes(), sigma_csv_path(out).read_bytes()) == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.sigma.csv"]  # no temp files

    # the second file failing must not replace the first either
    monkeypatch.undo()
    monkeypatch.setattr(export, "_csv_text_sigma", _boom)
    with pytest.raises(OSError):
        write_result(out, short)
    assert (out.read_bytes(), sigma_csv_path(out).read_bytes()) == good


def test_failed_npz_write_keeps_the_old_file(tmp_path, ternary, monkeypatch):
    out = tmp_path / "r.npz"
    write_result(out, ternary)
    good = out.read_bytes()
    monkeypatch.setattr(export.np, "savez", _boom)
    with pytest.raises(OSError):
        write_result(out, ternary)
    assert out.read_bytes() == good
    assert [p.name for p in tmp_path.iterdir()] == ["r.npz"]


def test_cli_failed_write_exits_2_and_keeps_the_old_file(tmp_path, monkeypatch, capsys):
    out = tmp_path / "r.npz"
    assert main(["run", "paper-ternary", "--steps", "30", "--output", str(out), "-q"]) == 0
    good = out.read_bytes()
    monkeypatch.setattr(export.np, "savez", _boom)
    assert main(["run", "paper-ternary", "--steps", "5", "--output", str(out)]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and "nothing was written" in err
    assert out.read_bytes() == good
    assert [p.name for p in tmp_path.iterdir()] == ["r.npz"]


# -- CLI ---------------------------------------------------------------------------


def test_cli_csv_output(tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert main(["run", "paper-ternary", "--steps", "30", "--output", str(out)]) == 0
    text = capsys.readouterr().out
    assert "optimum after 20 transitions" in text
    assert f"wrote {out}" in text and f"wrote {tmp_path / 'run.sigma.csv'}" in text
    header, rows = _read_csv(out)
    assert header == ["step", "component", "cell", "fraction"] and len(rows) == 31 * 3 * 7


def test_cli_csv_output_refuses_a_huge_table_before_the_run(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(export, "MAX_CSV_ROWS", 1000)
    assert (
        main(["run", "paper-ternary", "--steps", "100", "--output", str(tmp_path / "r.csv")]) == 2
    )
    assert "rows" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["r.txt", "r"])
def test_cli_bad_extension_exits_2(tmp_path, capsys, name):
    assert main(["run", "paper-ternary", "--output", str(tmp_path / name)]) == 2
    err = capsys.readouterr().err
    assert "unknown extension" in err and ".csv" in err and ".npz" in err
    assert list(tmp_path.iterdir()) == []


def test_cli_quiet_prints_nothing(tmp_path, capsys):
    assert main(["run", "binary", "--steps", "10", "-q", "--output", str(tmp_path / "r.json")]) == 0
    assert capsys.readouterr() == ("", "")
    assert (tmp_path / "r.json").exists()


# -- pandas / xarray, lazily ---------------------------------------------------------


def test_to_dataframe(ternary, timed):
    pd = pytest.importorskip("pandas")
    df = ternary.to_dataframe()
    assert list(df.columns) == ["step", "fine", "middle", "coarse", "mixture"]
    np.testing.assert_array_equal(df[["fine", "middle", "coarse"]].to_numpy(), ternary.sigma)
    assert int(df["step"][df["mixture"].idxmin()]) == ternary.optimum_mixture
    long = ternary.to_dataframe("states")
    assert list(long.columns) == ["step", "component", "cell", "fraction"]
    piv = long.pivot_table(index=["step", "component", "cell"], values="fraction", observed=True)
    assert len(piv) == ternary.states.size
    sel = long[(long.step == 7) & (long.component == "middle") & (long.cell == 3)]
    assert float(sel.fraction.iloc[0]) == ternary.states[7, 1, 2]
    assert isinstance(long.component.dtype, pd.CategoricalDtype)
    np.testing.assert_array_equal(timed.to_dataframe()["time"], timed.time)
    with pytest.raises(MarkovmixError, match="store_states"):
        simulate(load_scene("binary"), steps=3).to_dataframe("states")


def test_to_xarray(timed):
    pytest.importorskip("xarray")
    ds = timed.to_xarray()
    assert list(ds["component"].values) == ["fine", "middle", "coarse"]
    assert list(ds["cell"].values) == list(range(1, 8))
    np.testing.assert_array_equal(
        ds["states"].sel(component="coarse", cell=7).values, timed.states[:, 2, 6]
    )
    np.testing.assert_array_equal(ds["time"].values, timed.time)
    assert ds.attrs["time_unit"] == "min" and ds.attrs["optimum_mixture"] == 20
    assert int(ds["sigma_mixture"].argmin(dim="step")) == 20


def test_dataframe_without_pandas_says_how_to_install(ternary, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas -> ImportError
    monkeypatch.setitem(sys.modules, "xarray", None)
    with pytest.raises(MarkovmixError, match="pip install pandas"):
        ternary.to_dataframe()
    with pytest.raises(MarkovmixError, match="pip install xarray"):
        ternary.to_xarray()


# -- progress bar --------------------------------------------------------------------


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_draws_on_a_terminal_after_the_delay():
    calls: list[int] = []
    stream = _Tty()
    bar = ProgressBar(1000, stream=stream, delay=0.0, interval=0.0)

    def spy(k: int) -> None:
        calls.append(k)
        bar(k)

    simulate(load_scene("binary"), steps=1000, progress=spy, backend="numpy")
    bar.close()
    assert calls == [256, 512, 768, 1000]  # numpy: every 256 transitions and at the end
    text = stream.getvalue()
    assert text.count("\r") == 4 and text.endswith("\n")
    assert "1000/1000 transitions" in text and "100.0%" in text


def test_compiled_runs_report_progress_between_chunks(monkeypatch):
    from markovmix.engine import march as engine

    # chunks of about 0.1 s of work; a tiny budget makes a short run take several
    monkeypatch.setattr(engine, "_CHUNK_SECONDS", 1e-6)
    calls: list[int] = []
    r = simulate(load_scene("binary"), steps=1000, progress=calls.append, backend="numba")
    assert len(calls) > 2 and calls == sorted(calls) and calls[-1] == 1000
    plain = simulate(load_scene("binary"), steps=1000, backend="numba")
    # chunking does not change the run
    np.testing.assert_array_equal(r.sigma, plain.sigma)
    np.testing.assert_array_equal(r.final_state, plain.final_state)


def test_progress_bar_silent_when_quick_or_not_a_terminal():
    quick = _Tty()
    with ProgressBar(1000, stream=quick, delay=60.0) as bar:
        simulate(load_scene("binary"), steps=1000, progress=bar)
    assert quick.getvalue() == ""
    pipe = io.StringIO()  # not a TTY
    with ProgressBar(1000, stream=pipe, delay=0.0) as bar:
        simulate(load_scene("binary"), steps=1000, progress=bar)
    assert pipe.getvalue() == "" and not bar.enabled


@pytest.mark.parametrize("quiet", [False, True])
def test_cli_progress_bar_on_a_terminal_unless_quiet(monkeypatch, capsys, quiet):
    clock = iter(range(0, 10_000, 5))  # every reading 5 s later: the run looks slow
    monkeypatch.setattr(progress_mod.time, "monotonic", lambda: float(next(clock)))
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    argv = ["run", "binary", "--steps", "600"] + (["--quiet"] if quiet else [])
    assert main(argv) == 0
    if quiet:
        assert tty.getvalue() == ""
    else:
        assert "600/600 transitions" in tty.getvalue() and tty.getvalue().endswith("\n")
    capsys.readouterr()


def test_cli_no_progress_bar_when_stderr_is_not_a_terminal(monkeypatch, capsys):
    clock = iter(range(0, 10_000, 5))
    monkeypatch.setattr(progress_mod.time, "monotonic", lambda: float(next(clock)))
    assert main(["run", "binary", "--steps", "600"]) == 0
    assert capsys.readouterr().err == ""


def test_written_files_get_ordinary_permissions(tmp_path, ternary):
    import os
    import stat

    mask = os.umask(0o022)
    try:
        for name in ("r.json", "r.csv", "r.npz"):
            write_result(tmp_path / name, ternary)
        modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.iterdir()}
        assert modes == dict.fromkeys(["r.json", "r.csv", "r.sigma.csv", "r.npz"], 0o644)
        os.chmod(tmp_path / "r.json", 0o600)  # a replaced file keeps its permissions
        write_result(tmp_path / "r.json", ternary)
        assert stat.S_IMODE((tmp_path / "r.json").stat().st_mode) == 0o600
    finally:
        os.umask(mask)


def test_progress_bar_redraws_at_most_every_interval(monkeypatch):
    now = [0.0]
    monkeypatch.setattr(progress_mod.time, "monotonic", lambda: now[0])
    stream = _Tty()
    bar = ProgressBar(1000, stream=stream, delay=1.0, interval=0.5)
    for k, t in [(100, 0.5), (200, 1.0), (300, 1.2), (400, 1.6), (500, 1.7), (1000, 1.8)]:
        now[0] = t
        bar(k)
    # 0.5: within the delay; 1.0 drawn; 1.2 too soon; 1.6 drawn; 1.7 too soon; the end always
    assert [ln.split()[3] for ln in stream.getvalue().split("\r")[1:]] == [
        "200/1000",
        "400/1000",
        "1000/1000",
    ]


def test_cli_bad_output_paths_exit_2_before_the_run(tmp_path, capsys):
    (tmp_path / "r.sigma.csv").mkdir()
    (tmp_path / "d.json").mkdir()
    cases = [
        (tmp_path / "r.csv", "r.sigma.csv, which is a directory"),
        (tmp_path / "d.json", "is a directory"),
        (tmp_path / "missing" / "r.npz", "does not exist"),
    ]
    for out, msg in cases:
        assert main(["run", "paper-ternary", "--output", str(out)]) == 2
        captured = capsys.readouterr()
        assert msg in captured.err and captured.out == ""  # refused before the run
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.json", "r.sigma.csv"]
