"""docs/performance.md, its figures and the README's speed figures from the numbers of
benchmarks/run.py.

Every figure in the text is computed here from the measurements in ``res`` (the
structure run.py saves to benchmarks/results.json), so re-running the benchmark
re-derives the conclusions: ``python benchmarks/report.py`` re-writes the report and the
README's block between ``<!-- speed -->`` and ``<!-- /speed -->`` from an existing
benchmarks/results.json without measuring again (tests/test_docs.py checks that the
README's block is what this module writes from the committed results).
"""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MEASURES = (
    ("profiles", "profiles (volume fraction, 7 layers, t = 1, 2, 5 min)"),
    ("sigma", "sigma curve (max over t = 0..10 min)"),
    ("t_opt", "optimum mixing time t* (min)"),
)
FAMILIES = [
    "chain",
    "chain (numba)",
    "chain+Richardson",
    "ODE rtol=0.001",
    "ODE rtol=1e-06",
    "ODE rtol=1e-09",
    "ODE+Richardson rtol=1e-06",
    "ODE+Richardson rtol=1e-09",
    "ODE muscl rtol=1e-06",
    "ODE muscl rtol=1e-09",
    "FiPy",
    "FiPy+Richardson(dt)",
]


def fmt_t(s: float) -> str:
    if s < 1e-3:
        return f"{s * 1e6:.3g} µs"
    if s < 1:
        return f"{s * 1e3:.3g} ms"
    return f"{s:.3g} s"


def _rows(res: dict[str, Any], family: str) -> list[dict[str, Any]]:
    return [r for r in res["precision"]["rows"] if r["method"] == family]


def cost_per_digit(rows: list[dict[str, Any]], key: str) -> float | None:
    """Factor in wall time per factor 10 in error: 10**(-slope) of log t vs log err,
    fitted over the points where the error still decreases (a floor is left out)."""
    pts = sorted(((r["seconds"], r["errors"][key]) for r in rows), key=lambda p: p[0])
    keep = [pts[0]] if pts else []
    for p in pts[1:]:
        if p[1] < keep[-1][1] * 0.9:  # still improving
            keep.append(p)
    if len(keep) < 2:
        return None
    t, e = np.log10([p[0] for p in keep]), np.log10([p[1] for p in keep])
    slope = np.polyfit(e, t, 1)[0]  # d log t / d log e (negative)
    return float(10 ** (-slope))


def observed_order(rows: list[dict[str, Any]], key: str) -> float | None:
    """Slope of log err against log m (-p: error ~ dx^p)."""
    pts = [(r["m"], r["errors"][key]) for r in rows if r.get("m")]
    if len(pts) < 2:
        return None
    m, e = np.log([p[0] for p in pts]), np.log([max(p[1], 1e-300) for p in pts])
    return float(-np.polyfit(m, e, 1)[0])


def cheapest(res: dict[str, Any], key: str, target: float) -> dict[str, Any] | None:
    ok = [r for r in res["precision"]["rows"] if r["errors"][key] <= target]
    return min(ok, key=lambda r: r["seconds"]) if ok else None


def cheapest_per_family(res: dict[str, Any], key: str, target: float) -> dict[str, dict[str, Any]]:
    out = {}
    for fam in FAMILIES:
        ok = [r for r in _rows(res, fam) if r["errors"][key] <= target]
        if ok:
            out[fam] = min(ok, key=lambda r: r["seconds"])
    return out


# -- figures --------------------------------------------------------------------------------


def figures(res: dict[str, Any], figdir: Path) -> list[str]:
    try:
        import matplotlib
    except ImportError:  # the report is still written, without figures
        print("matplotlib is not installed: no figures (pip install matplotlib)")
        return []
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figdir.mkdir(parents=True, exist_ok=True)
    made = []
    if "precision" in res:
        styles = {
            "chain": ("C0", "o", "-"),
            "chain (numba)": ("C4", "o", "-"),
            "chain+Richardson": ("C0", "s", "--"),
            "ODE rtol=0.001": ("C1", "v", ":"),
            "ODE rtol=1e-06": ("C1", "o", "-"),
            "ODE rtol=1e-09": ("C1", "^", "-."),
            "ODE+Richardson rtol=1e-06": ("C3", "s", "--"),
            "ODE+Richardson rtol=1e-09": ("C3", "D", "-."),
            "ODE muscl rtol=1e-06": ("C5", "o", "-"),
            "ODE muscl rtol=1e-09": ("C5", "^", "-."),
            "FiPy": ("C2", "P", "-"),
            "FiPy+Richardson(dt)": ("C2", "X", "none"),
        }
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), constrained_layout=True)
        for ax, (key, title) in zip(axes, MEASURES):
            for fam in FAMILIES:
                rows = _rows(res, fam)  # in refinement order
                if not rows:
                    continue
                c, mk, ls = styles[fam]
                ax.loglog(
                    [r["seconds"] for r in rows],
                    [max(r["errors"][key], 1e-16) for r in rows],
                    color=c,
                    marker=mk,
                    linestyle=ls,
                    label=fam,
                )
                if fam in ("chain", "ODE rtol=1e-06", "ODE muscl rtol=1e-06", "FiPy"):
                    for r in rows:
                        ax.annotate(
                            r["label"].replace("m=", ""),
                            (r["seconds"], r["errors"][key]),
                            fontsize=6,
                            xytext=(3, 3),
                            textcoords="offset points",
                        )
            ax.set_xlabel("wall time of one run (s), median")
            ax.set_ylabel("error vs converged reference")
            ax.set_title(title, fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
        axes[0].legend(fontsize=7)
        fig.suptitle("Work-precision: paper experiment at fixed physics (H = 7 cm, 10 min)")
        fig.savefig(figdir / "work_precision.png", dpi=120)
        plt.close(fig)
        made.append("work_precision.png")
    if "engine" in res:
        from engine_bench import engine_figure

        fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
        engine_figure(res, axes[0], axes[1])
        fig.savefig(figdir / "engine.png", dpi=120)
        plt.close(fig)
        made.append("engine.png")
    return made


# -- text ------------------------------------------------------------------------------------


def write_report(res: dict[str, Any], doc: Path, figdir: Path, readme: Path | None = None) -> None:
    """docs/performance.md (``doc``) and its figures, and with ``readme`` the README's
    block of speed figures."""
    made = figures(res, figdir)
    res = dict(res, figures=made)
    L: list[str] = []
    mach = res["machine"]
    L += [
        "# Performance: speed against error, and the engine",
        "",
        "Generated by `benchmarks/run.py`; every number below is measured, and re-running the "
        "command re-derives the text. Do not edit by hand.",
        "",
        f"- command: `{res['command'].strip()}` (started {res['started']}, took "
        f"{res['elapsed_s'] / 60:.1f} min)",
        *[
            f"- the {name} section: measured by `{v['command'].strip()}` (started "
            f"{v['started']}"
            + (f", load {v['load_start']:.2f})" if v.get("load_start") is not None else ")")
            + f" on {_machine(v.get('machine', mach))}"
            for name, v in sorted(res.get("parts", {}).items())
        ],
        f"- this command ran on {_machine(mach)}",
        f"- load average (1 min) at start {res['load_start'][0]:.2f}, at end "
        f"{res['load_end'][0]:.2f}; the machine was shared with other work, so each "
        "group of measurements lists its own load. Times are medians of repeated runs "
        "(`time.perf_counter`); the raw numbers, with minima and CPU times, are in "
        "`benchmarks/results.json`.",
        "",
    ]
    if "precision" in res and "engine" in res:
        L += summary_text(res)
    if "precision" in res:
        L += precision_text(res, made)
    if "engine" in res and "api" in res:
        L += api_text(res)
    if "engine" in res:
        from engine_bench import engine_text

        L += engine_text(res)
        if "engine.png" in made:
            L += [
                "![the engine: march against m (internal), and each goal measured over its "
                "limit](figures/engine.png)",
                "",
            ]
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text("\n".join(L) + "\n")
    if readme is not None and "engine" in res:
        write_readme_block(readme, readme_speed(res))


# -- the public paths, and the README's figures -------------------------------------------

README_START = "<!-- speed: written by benchmarks/report.py from benchmarks/results.json -->"
README_END = "<!-- /speed -->"


def _machine(m: dict[str, Any]) -> str:
    """The machine and the versions a part was measured with, in one line."""
    return (
        f"{m['cpu']}, {m['cores']} cores ({m['platform']}); Python {m['python']}, numpy "
        f"{m['numpy']}, scipy {m['scipy']}, numba {m['numba']}"
        + (f", FiPy {m['fipy']}" if m.get("fipy") else "")
    )


def _when(res: dict[str, Any], part: str) -> str:
    """``date, load L``: when the part of ``res`` was measured and the load at its start."""
    info = res.get("parts", {}).get(part, {})
    date = info.get("started", res["started"]).split()[0]
    load = info.get("load_start")
    return date + ("" if load is None else f", load {load:.2f}")


def api_text(res: dict[str, Any]) -> list[str]:
    """The section of docs/performance.md on what a user calls: ``simulate``,
    ``simulate_batch`` and the command, against the internal ``march`` on arrays."""
    E, A = res["engine"], res["api"]
    lp, st = E["loop"], E["startup"]
    B, T = A["B"], A["transitions"]
    rows = [
        (
            "`simulate`, auto (after it switched to numba)",
            f"the paper's case in-process ({lp['steps']} transitions), in a loop",
            fmt_t(lp["simulate"]["median"]),
            "engine",
        ),
        ("`simulate`, numpy backend", "the same", fmt_t(lp["numpy"]["median"]), "engine"),
    ]
    for backend in ("numba", "numpy", "auto"):
        r = A[backend]
        label = backend if backend != "auto" else f"auto (ran on {r['ran_on']})"
        rows.append(
            (
                f"`simulate_batch`, {label}",
                f"{B} paper-size scenes x {T} transitions",
                f"{fmt_t(r['median'])}: {_rate(r['rate_median'])} scene-transitions/s",
                "api",
            )
        )
    rows += [
        (
            "`march` on the compiled arrays, numba (internal path: what `simulate_batch` runs)",
            f"the same {B} scenes, in the same run",
            f"{fmt_t(A['march']['median'])}: {_rate(A['march']['rate_median'])} "
            "scene-transitions/s",
            "api",
        ),
        (
            "`markovmix run paper-ternary`",
            f"the whole process, cache warm (median of {st['run']['runs']})",
            f"{st['run']['median']:.3f} s",
            "engine",
        ),
    ]
    facade = A["numba"]["median"] - A["march"]["median"]
    return [
        "## What a user calls: `simulate`, `simulate_batch`, the command",
        "",
        "The public paths, each measured as a user calls it; `march` on arrays is the internal "
        "path beneath them, for comparison. The scenes of `simulate_batch` are the paper's "
        "ternary case with its dispersion drawn in [0.1, 0.25], built before the call "
        f"(validating {B} of them took {A['build_s']:.2f} s more). The goals, as ratios to "
        "yardsticks measured beside them, are in the engine section below.",
        "",
        "| path | what | median wall time | measured |",
        "|---|---|---|---|",
        *[f"| {a} | {w} | {t} | {_when(res, part)} |" for a, w, t, part in rows],
        "",
        f"Of the `simulate_batch` time on numba, {fmt_t(max(facade, 0.0))} is not the march "
        f"(medians of the same run): compiling each of the {B} scenes, checking and stacking "
        "the batch, and building the batch's result.",
        "",
    ]


def _count(n: int) -> str:
    """``10^4`` for a power of ten, else the number."""
    k = len(str(n)) - 1
    return f"10^{k}" if n == 10**k and k > 1 else str(n)


def _rate(x: float) -> str:
    """A rate in two digits, ``1.3e6``."""
    return f"{x:.2g}".replace("e+0", "e").replace("e+", "e")


# -- the goals, as ratios ---------------------------------------------------------------


def goals(E: dict[str, Any]) -> list[dict[str, Any]]:
    """Each goal: what it asks, the limit, the measured ratio and whether it is met."""
    lp, b, cc, g = E["loop"], E["batch"], E["cli_cold"], E["big"]
    st, gr = E["startup"], E["grid"]
    yard = b["yardstick"]["rate"]
    rows = [
        (
            "loop",
            "`simulate(scene)` in a loop, default arguments, after `auto` switched to numba, "
            "against the plain compiled loop",
            "≤",
            2.0,
            lp["simulate"]["median"] / lp["yardstick"]["median"],
            f"{fmt_t(lp['simulate']['median'])} against {fmt_t(lp['yardstick']['median'])}",
        ),
        (
            "batch",
            f"{_count(b['B'])} paper scenes through `simulate_batch(scenes)`: "
            "scene-transitions/s against one compiled scene's",
            "≥",
            1.5,
            b["scenes"]["rate"] / yard,
            f"{_rate(b['scenes']['rate'])}/s against {_rate(yard)}/s",
        ),
        (
            "vary",
            'the same through `simulate_batch(scene, vary={"dispersion": array})`',
            "≥",
            1.5,
            b["vary"]["rate"] / yard,
            f"{_rate(b['vary']['rate'])}/s against {_rate(yard)}/s",
        ),
        (
            "cold",
            f"`markovmix run paper-ternary --steps {cc['steps']}` on a cold cache, default "
            "backend, against `--backend numpy`",
            "≤",
            1.2,
            cc["default"]["median"] / cc["numpy"]["median"],
            f"{cc['default']['median']:.2f} s (ran on {', '.join(cc['ran_on'])}) against "
            f"{cc['numpy']['median']:.2f} s",
        ),
        (
            "big",
            f"one transition at m = {_count(g['m'])}, N = 3, sigma included, through "
            "`simulate`, in copies of the state",
            "≤",
            3.0,
            g["simulate"]["per"] / g["copy"],
            f"{fmt_t(g['simulate']['per'])} a transition, a copy {fmt_t(g['copy'])}",
        ),
        (
            "compile",
            "the cold compile for `markovmix run paper-ternary --backend numba` (empty cache "
            f"minus warm, whole processes), seconds on {E['cores']} cores",
            "≤",
            10.0,
            E["compile"]["compile_s"],
            "median of "
            + ", ".join(
                f"{r['cold_s']:.1f} − {r['warm_median_s']:.2f} s" for r in E["compile"]["runs"]
            ),
        ),
        (
            "startup",
            '`markovmix run paper-ternary` (warm) against `python -c "import numpy, scipy, '
            'pydantic"`, whole processes',
            "≤",
            2.0,
            st["run"]["median"] / st["bare"]["median"],
            f"{st['run']['median']:.3f} s against {st['bare']['median']:.3f} s",
        ),
        (
            "grid",
            f"a {gr['columns']} x {gr['cells_per_column']} grid (lateral dispersion 0.1) "
            f"against a chain of {gr['cells']} cells, per cell-transition on numba",
            "≤",
            1.5,
            gr["grid"]["per_cell"] / gr["chain"]["per_cell"],
            f"{fmt_t(gr['grid']['per_cell'])} against {fmt_t(gr['chain']['per_cell'])}",
        ),
        (
            "grid_flow",
            "the same grid with a flow (throughput 0.05)",
            "≤",
            1.5,
            gr["grid_flow"]["per_cell"] / gr["chain"]["per_cell"],
            f"{fmt_t(gr['grid_flow']['per_cell'])} against {fmt_t(gr['chain']['per_cell'])}",
        ),
    ]
    labels = {
        "loop": "`simulate` in a loop",
        "batch": "`simulate_batch`",
        "vary": "`simulate_batch` with vary",
        "cold": "the long run on a cold cache",
        "big": f"a transition at m = {_count(g['m'])}",
        "compile": "the cold compile",
        "startup": "the command's start-up",
        "grid": "the grid",
        "grid_flow": "the grid with a flow",
    }
    out = []
    for key, what, sense, limit, ratio, detail in rows:
        met = ratio <= limit if sense == "≤" else ratio >= limit
        # how far from the goal: > 1 is missed, by that factor
        off = ratio / limit if sense == "≤" else limit / max(ratio, 1e-300)
        out.append(
            {
                "key": key,
                "label": labels[key],
                "what": what,
                "sense": sense,
                "limit": limit,
                "ratio": ratio,
                "detail": detail,
                "met": met,
                "off": off,
            }
        )
    return out


def goal_value(g: dict[str, Any]) -> str:
    """A goal's measured value in its own unit (a ratio, seconds or copies)."""
    if g["key"] == "compile":
        return f"{g['ratio']:.1f} s"
    if g["key"] == "big":
        return f"{g['ratio']:.1f} copies"
    return f"{g['ratio']:.2f}×"


def goal_limit(g: dict[str, Any]) -> str:
    """A goal's limit with its sense, ``≤ 2×``."""
    unit = {"compile": " s", "big": " copies"}.get(g["key"], "×")
    return f"{g['sense']} {g['limit']:g}{unit}"


def readme_speed(res: dict[str, Any]) -> str:
    """The README's bullet of speed figures: the public API only, each figure with the path
    it measured, its ratio to the yardstick measured beside it, and when."""
    E = res["engine"]
    G = {g["key"]: g for g in goals(E)}
    lp, b, big, st = E["loop"], E["batch"], E["big"], E["startup"]
    text = (
        "- **Speed**, measured by `python benchmarks/run.py` on a shared machine as ratios to "
        "yardsticks timed beside them (docs/performance.md gives every figure with its goal, "
        "machine and load, and the raw numbers are in `benchmarks/results.json`; "
        f"{_when(res, 'engine')}): the paper's case through `simulate` in a loop takes "
        f"{fmt_t(lp['simulate']['median'])}, {G['loop']['ratio']:.2f}× a plain compiled loop; "
        f"{_count(b['B'])} paper scenes through `simulate_batch` run at "
        f"{_rate(b['scenes']['rate'])} scene-transitions/s, {G['batch']['ratio']:.2f}× one "
        f"compiled scene; a transition at m = {_count(big['m'])} through `simulate` costs "
        f"{G['big']['ratio']:.1f} copies of the state; a 64 × 64 grid costs "
        f"{G['grid']['ratio']:.2f}× a chain of as many cells per cell-transition; "
        f"`markovmix run paper-ternary` takes {st['run']['median']:.2f} s as a whole process, "
        f"{G['startup']['ratio']:.2f}× a bare Python that imports numpy, scipy and pydantic."
    )
    return textwrap.fill(
        text, width=95, subsequent_indent="  ", break_on_hyphens=False, break_long_words=False
    )


def write_readme_block(readme: Path, block: str) -> None:
    """Replace the README's text between :data:`README_START` and :data:`README_END`."""
    text = readme.read_text(encoding="utf-8")
    head, sep, rest = text.partition(README_START + "\n")
    _, sep2, tail = rest.partition(README_END)
    if not sep or not sep2:
        raise SystemExit(f"{readme}: no block {README_START} ... {README_END} to write")
    readme.write_text(head + sep + block + "\n" + sep2 + tail, encoding="utf-8")


def precision_text(res: dict[str, Any], made: list[str]) -> list[str]:
    P = res["precision"]
    ref = P["reference"]
    info = P["reference_info"]
    L = [
        "## Speed against error",
        "",
        "**Problem.** The paper's experiment at fixed physics (`markovmix."
        "paper_experiment(m)`): H = 7 cm, D = 2 cm²/min, V12 = 2.1, V13 = 2.95, "
        "V23 = 1.1 cm/min, layers fine 1 cm / middle 2 cm / coarse 4 cm from the top, "
        "10 min, dt = 0.1 (7/m)² min (d = 0.2 at every m; m = 7 is the paper's chain).",
        "",
        "**Errors** against the converged reference, like with like on the seven 1-cm layers "
        "(as `markovmix.solvers.convergence`: every method's state is averaged over each layer, "
        "and "
        "sigma is the whole-mixture sigma of those seven layer averages, `coarse_sigma`): the "
        "optimum mixing time t* (minimum of that sigma, the vertex of the parabola through the "
        "smallest sample and its neighbours, `parabola_minimum`), the sigma curve (largest "
        "deviation over t = 0, 0.1, ..., 10 min), and the profiles (largest deviation of any "
        "component's layer-averaged volume fraction at t = 1, 2 and 5 min).",
        "",
        f"**Reference.** The continuous-time ODE (`solve_continuous`, BDF, rtol = "
        f"{info['rtol']:g}) at m = {', '.join(map(str, info['grids']))}, extrapolated to "
        "dx -> 0 by Richardson twice (orders 1 then 2). t* = "
        f"{ref['t_opt']:.5f} min, sigma_min ≈ {min(ref['sigma']):.5f}. Its own error, "
        "estimated by the distance between the one-level and two-level extrapolations: t* "
        f"{info['one_vs_two_level']['t_opt']:.1e} min, sigma "
        f"{info['one_vs_two_level']['sigma']:.1e}, profiles "
        f"{info['one_vs_two_level']['profiles']:.1e}: errors below about that level are not "
        "resolved by this reference.",
        "",
    ]
    fipy_rows = _rows(res, "FiPy") + _rows(res, "FiPy+Richardson(dt)")
    if fipy_rows:
        best = min(fipy_rows, key=lambda r: r["errors"]["profiles"])
        raw = [r for r in _rows(res, "FiPy") if "fullness" in r]
        full = max(r["fullness"] for r in raw) if raw else float("nan")
        vol = max(r["volume"] for r in raw) if raw else float("nan")
        L += [
            f"The independent FiPy solution of the continuum PDE (best: {best['method']} "
            f"{best['label']}) is within {best['errors']['profiles']:.1e} (profiles), "
            f"{best['errors']['sigma']:.1e} (sigma) and {best['errors']['t_opt']:.1e} min (t*) "
            "of this reference"
            + (
                ", and its error falls as its grid and time step are "
                "refined: an independent check that the chain, the ODE and the PDE converge to "
                "the same limit, down to that level"
                if _falls(_rows(res, "FiPy"))
                else " (its error does not fall monotonically with refinement in this run)"
            )
            + ". Below it the reference is checked only by its own "
            "consistency (the one- vs two-level spread above), and the ODE+Richardson "
            "errors below about 1e-4 compare the ODE with finer grids of the same ODE. "
            f"FiPy conserves each component's volume to {vol:.1e} (flux form); its cells stay "
            f"full only to {full:.1e}, the Picard residual of the velocities lagged by one "
            "sweep.",
            "",
        ]
    L += [
        "**Methods.**",
        "- *chain*: the discrete Markov chain of `paper_experiment(m).to_scene()`; the time "
        "is that of `simulate` itself on the numpy backend, and the errors come from the "
        "same march observed on the layers every transition (as "
        "`markovmix.solvers.convergence.run_level`); "
        "dt ∝ dx², so the number of transitions grows as m² and the cost as m³. *chain "
        "(numba)*: the same on the numba backend (the same results to 1e-13, so the same "
        "errors).",
        "- *chain+Richardson*: 2 Q(2m) − Q(m) from the chain at m and 2m on the numba "
        "backend (cost: both runs).",
        "- *ODE rtol=…*: `solve_continuous(paper_experiment(m), rtol=…, atol=rtol·1e-3)`, "
        "BDF with a banded (block-tridiagonal) Jacobian, 1001 output times.",
        "- *ODE+Richardson*: 2 Q(2m) − Q(m) from the ODE at m and 2m.",
        '- *ODE muscl rtol=…*: the same with `scheme="muscl"` (van Leer-limited '
        "second-order segregation flux, central dispersion; docs/continuum.md).",
        "- *FiPy*: benchmarks/fipy_solver.py, the continuum PDE (advection-diffusion with "
        "the segregation velocity and the return flux) on a uniform grid of nx cells, "
        "central differences, implicit Euler with time step dt and "
        f"{P['fipy'].get('sweeps', '?')} Picard sweeps per step (velocities lagged one "
        "sweep), the N equations solved one by one. *FiPy+Richardson(dt)*: 2 Q(dt/2) − Q(dt) "
        "at fixed nx (implicit Euler is first order in dt).",
        "",
    ]
    if not P["fipy"]["available"]:
        L += [f"FiPy was not available: {P['fipy'].get('reason', '')}", ""]
    if "work_precision.png" in made:
        L += ["![work-precision](figures/work_precision.png)", ""]
    # the table
    L += [
        "| method | setting | wall time (median) | runs | load | err t* (min) | err sigma | "
        "err profiles |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in P["rows"]:
        e = r["errors"]
        L.append(
            f"| {r['method']} | {r['label']} | {fmt_t(r['seconds'])} | {r['repeats']} | "
            f"{r['load'][0]:.1f} | {e['t_opt']:.2e} | {e['sigma']:.2e} | "
            f"{e['profiles']:.2e} |"
        )
    L.append("")
    # m = 7
    m7 = [r for r in _rows(res, "chain") if r["m"] == 7]
    if m7:
        e = m7[0]["errors"]
        sig_ref_max = max(ref["sigma"])
        L += [
            "### How accurate is the paper's m = 7?",
            "",
            f"Against the continuum limit, the chain with m = 7 (dt = 0.1 min) puts the optimum "
            f"mixing time at {ref['t_opt'] + e['t_opt_signed']:.3f} min instead of "
            f"{ref['t_opt']:.3f} min ({100 * e['t_opt_signed'] / ref['t_opt']:+.1f} %); its "
            "sigma curve is off by up to "
            f"{e['sigma']:.3f} (the curve starts at {sig_ref_max:.3f} and its minimum is "
            f"{min(ref['sigma']):.3f}, so {100 * e['sigma'] / min(ref['sigma']):.0f} % of the "
            f"minimum); its layer-averaged profiles are off by up to {e['profiles']:.3f} in "
            "volume fraction. This is mostly the spatial error of the upwind chain (numerical "
            "diffusion ~ V dx / 2, comparable with D at dx = 1 cm): the ODE at m = 7, which has "
            "no time-step error, has the same profile error"
            + _same_m7(res)
            + ". The chain converges at first order in dx: observed orders "
            + ", ".join(
                f"{k} {observed_order(_rows(res, 'chain'), k):.2f}"
                for k, _ in MEASURES
                if observed_order(_rows(res, "chain"), k)
            )
            + " (slope of log error against log m).",
            "",
        ]
    # cost per digit
    L += [
        "### What does each extra digit cost?",
        "",
        "Factor by which the wall time grows for each tenfold reduction of the error, fitted "
        "(log time against log error) over each method's settings while its error still "
        "decreases:",
        "",
        "| method | profiles | sigma curve | t* |",
        "|---|---|---|---|",
    ]
    for fam in FAMILIES:
        rows = _rows(res, fam)
        if len(rows) < 2:
            continue
        vals = [cost_per_digit(rows, k) for k, _ in MEASURES]
        L.append(f"| {fam} | " + " | ".join("—" if v is None else f"×{v:.3g}" for v in vals) + " |")
    L += [
        "",
        "Asymptotically the chain's cost grows as m³ (m cells × m² transitions, dt ∝ dx²) "
        "while its error falls as 1/m: 10³ per digit. Over the measured range the fixed cost "
        "of a transition (tens of µs, see Throughput) still dominates at small m, so the "
        "fitted factor is smaller. The ODE's cost grows at most linearly in m (banded "
        "solves, a step count set by the tolerance, not by m), with the same first-order "
        "spatial error; its tolerance hardly changes the error until the spatial error "
        "falls to the tolerance's level, so loose tolerances are the cheapest at coarse m. "
        "Richardson extrapolation over (m, 2m) removes the first-order term for the price "
        "of one extra run at half the cells.",
        "",
    ]
    # which method
    L += [
        "### Which method for a given accuracy?",
        "",
        "Cheapest measured setting of each method that reaches a profile error (volume "
        "fraction, 7 layers) at or below the target; the overall cheapest is in bold:",
        "",
        "| target | " + " | ".join(FAMILIES) + " |",
        "|---|" + "---|" * len(FAMILIES),
    ]
    for target in (2e-1, 1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5):
        per = cheapest_per_family(res, "profiles", target)
        if not per:
            L.append(f"| {target:g} | " + " | ".join("—" for _ in FAMILIES) + " |")
            continue
        best = min(per.values(), key=lambda r: r["seconds"])
        cells = []
        for fam in FAMILIES:
            r = per.get(fam)
            if r is None:
                cells.append("—")
            else:
                s = f"{r['label']}: {fmt_t(r['seconds'])}"
                cells.append(f"**{s}**" if r is best else s)
        L.append(f"| {target:g} | " + " | ".join(cells) + " |")
    L += ["", _advice(res)]
    if "engine" in res:
        b = res["engine"]["batch"]
        ch7 = [r for r in _rows(res, "chain (numba)") if r["m"] == 7]
        per_scene = b["transitions"] / b["scenes"]["rate"]
        L += [
            "",
            f"Many scenes at the paper's resolution: in a batch of {b['B']} through "
            f"`simulate_batch`, one scene of {b['transitions']} transitions costs "
            f"{fmt_t(per_scene)} ({_when(res, 'engine')})"
            + (
                f", against {fmt_t(ch7[0]['seconds'])} for one m = 7 run of `simulate` on its "
                f"own above ({_when(res, 'precision')})"
                if ch7
                else ""
            )
            + " (see the engine section).",
        ]
    L.append("")
    return L


def summary_text(res: dict[str, Any]) -> list[str]:
    """The four questions of issue 4, answered from the measurements."""
    ref = res["precision"]["reference"]
    L = ["## Answers in brief", ""]
    m7 = [r for r in _rows(res, "chain") if r["m"] == 7]
    if m7:
        e = m7[0]["errors"]
        L.append(
            f"1. **The paper's m = 7** is accurate to about {e['profiles']:.2f} in volume "
            f"fraction (layer profiles), {e['sigma']:.3f} in sigma and "
            f"{abs(e['t_opt_signed']):.2f} min "
            f"({100 * abs(e['t_opt_signed']) / ref['t_opt']:.0f} %) in the optimum mixing "
            f"time t* = {ref['t_opt']:.3f} min of the continuum limit."
        )
    digits = []
    for fam in (
        "chain",
        "chain+Richardson",
        "ODE rtol=0.001",
        "ODE rtol=1e-06",
        "ODE+Richardson rtol=1e-06",
        "ODE+Richardson rtol=1e-09",
        "FiPy",
    ):
        rows = _rows(res, fam)
        v = cost_per_digit(rows, "profiles") if len(rows) >= 2 else None
        if v is not None:
            digits.append(f"{fam} ×{v:.2g}")
    L.append(
        "2. **Each extra digit** (profile error ÷ 10) multiplies the wall time by: "
        + ", ".join(digits)
        + " (fits over the measured settings; table below)."
    )
    picks = []
    for target in (1e-1, 1e-2, 1e-3, 1e-4):
        r = cheapest(res, "profiles", target)
        picks.append(
            f"≤ {target:g}: {r['method']} {r['label']} ({fmt_t(r['seconds'])})"
            if r
            else f"≤ {target:g}: none of the measured settings"
        )
    L.append(
        "3. **Which method**: the cheapest measured setting for a profile error "
        + "; ".join(picks)
        + "."
    )
    G = goals(res["engine"])
    met = sum(g["met"] for g in G)
    L += [
        "4. **Cost**, through the public API against yardsticks timed beside it "
        f"({_when(res, 'engine')}): "
        + "; ".join(f"{g['label']} {goal_value(g)} (goal {goal_limit(g)})" for g in G)
        + f". {met} of {len(G)} goals met; the engine section below says what bounds "
        "the others.",
        "",
    ]
    ch = _rows(res, "chain")
    if len(ch) >= 3:
        s = np.polyfit(
            np.log([r["m"] for r in ch[-3:]]), np.log([r["seconds"] for r in ch[-3:]]), 1
        )[0]
        L += [
            f"A whole chain run at fixed physics costs ∝ m^{s:.1f} over its three finest "
            "measured levels (m cells × m² transitions: m³ asymptotically).",
            "",
        ]
    return L


def _falls(rows: list[dict[str, Any]]) -> bool:
    e = [r["errors"]["profiles"] for r in rows]
    return len(e) >= 2 and all(b < a for a, b in zip(e[:-1], e[1:]))


def _same_m7(res: dict[str, Any]) -> str:
    r = [x for x in _rows(res, "ODE rtol=1e-06") if x["m"] == 7]
    return f" ({r[0]['errors']['profiles']:.3f})" if r else ""


def _advice(res: dict[str, Any]) -> str:
    parts = []
    for target in (1e-1, 1e-2, 1e-3):
        r = cheapest(res, "profiles", target)
        if r:
            parts.append(
                f"for profile errors of {target:g} the cheapest is {r['method']} "
                f"({r['label']}, {fmt_t(r['seconds'])})"
            )
        else:
            parts.append(f"no measured setting reached {target:g}")
    return "In short: " + "; ".join(parts) + "."


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))  # engine_bench, beside this file
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "results.json"
    write_report(
        json.loads(path.read_text()),
        ROOT / "docs" / "performance.md",
        ROOT / "docs" / "figures",
        ROOT / "README.md",
    )
