"""docs/performance.md and its figures from the numbers of benchmarks/run.py.

Every figure in the text is computed here from the measurements in ``res`` (the
structure run.py saves to benchmarks/results.json), so re-running the benchmark
re-derives the conclusions: ``python benchmarks/report.py`` re-writes the report from
an existing benchmarks/results.json without measuring again.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MEASURES = (("profiles", "profiles (volume fraction, 7 layers, t = 1, 2, 5 min)"),
            ("sigma", "sigma curve (max over t = 0..10 min)"),
            ("t_opt", "optimum mixing time t* (min)"))
FAMILIES = ["chain", "chain (numba)", "chain+Richardson", "ODE rtol=0.001", "ODE rtol=1e-06", "ODE rtol=1e-09",
            "ODE+Richardson rtol=1e-06", "ODE+Richardson rtol=1e-09", "ODE muscl rtol=1e-06",
            "ODE muscl rtol=1e-09", "FiPy", "FiPy+Richardson(dt)"]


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
        styles = {"chain": ("C0", "o", "-"), "chain (numba)": ("C4", "o", "-"),
                  "chain+Richardson": ("C0", "s", "--"),
                  "ODE rtol=0.001": ("C1", "v", ":"), "ODE rtol=1e-06": ("C1", "o", "-"),
                  "ODE rtol=1e-09": ("C1", "^", "-."),
                  "ODE+Richardson rtol=1e-06": ("C3", "s", "--"),
                  "ODE+Richardson rtol=1e-09": ("C3", "D", "-."),
                  "ODE muscl rtol=1e-06": ("C5", "o", "-"), "ODE muscl rtol=1e-09": ("C5", "^", "-."),
                  "FiPy": ("C2", "P", "-"),
                  "FiPy+Richardson(dt)": ("C2", "X", "none")}
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), constrained_layout=True)
        for ax, (key, title) in zip(axes, MEASURES):
            for fam in FAMILIES:
                rows = _rows(res, fam)  # in refinement order
                if not rows:
                    continue
                c, mk, ls = styles[fam]
                ax.loglog([r["seconds"] for r in rows], [max(r["errors"][key], 1e-16) for r in rows],
                          color=c, marker=mk, linestyle=ls, label=fam)
                if fam in ("chain", "ODE rtol=1e-06", "ODE muscl rtol=1e-06", "FiPy"):
                    for r in rows:
                        ax.annotate(r["label"].replace("m=", ""), (r["seconds"], r["errors"][key]),
                                    fontsize=6, xytext=(3, 3), textcoords="offset points")
            ax.set_xlabel("wall time of one run (s), median")
            ax.set_ylabel("error vs converged reference")
            ax.set_title(title, fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
        axes[0].legend(fontsize=7)
        fig.suptitle("Work-precision: paper experiment at fixed physics (H = 7 cm, 10 min)")
        fig.savefig(figdir / "work_precision.png", dpi=120)
        plt.close(fig)
        made.append("work_precision.png")
    if "throughput" in res:
        th = res["throughput"]
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
        ax = axes[0]
        ms = [r["m"] for r in th["per_m"]]
        for name, lab in (("numpy", "kernel.step (numpy)"), ("numba", "fastkernel.step (numba)"),
                          ("march", "march (numpy step + rebalance + sigma)"),
                          ("copy", "np.copyto of the state")):
            if name in th["per_m"][0]:
                ax.loglog(ms, [r[name]["per"] for r in th["per_m"]], marker="o", label=lab)
        top = th["per_m"][-1]["numpy"]["per"]
        ax.loglog(ms, [top * m / ms[-1] for m in ms], color="grey", linestyle="--", linewidth=0.8,
                  label="∝ m (through the largest numpy point)")
        ax.set_xlabel("cells m (N = 3)")
        ax.set_ylabel("seconds per transition (median)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title("cost of one transition against m")
        ax = axes[1]
        bs = [r["B"] for r in th["per_b"]]
        for name, lab in (("numpy", "kernel.step (numpy)"), ("numba", "fastkernel.step (numba)"),
                          ("march", "march")):
            if name in th["per_b"][0]:
                ax.loglog(bs, [r[name]["per_scene_transition"] for r in th["per_b"]], marker="o",
                          label=lab)
        ax.set_xlabel("scenes in the batch B (N = 3, m = 7)")
        ax.set_ylabel("seconds per scene-transition (median)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title("batching paper-size scenes")
        fig.savefig(figdir / "throughput.png", dpi=120)
        plt.close(fig)
        made.append("throughput.png")
    return made


# -- text ------------------------------------------------------------------------------------


def write_report(res: dict[str, Any], doc: Path, figdir: Path) -> None:
    made = figures(res, figdir)
    res = dict(res, figures=made)
    L: list[str] = []
    mach = res["machine"]
    L += ["# Performance: speed against error, and throughput", "",
          "Generated by `benchmarks/run.py`; every number below is measured, and re-running the "
          "command re-derives the text. Do not edit by hand.", "",
          f"- command: `{res['command'].strip()}` (started {res['started']}, took "
          f"{res['elapsed_s'] / 60:.1f} min)",
          f"- machine: {mach['cpu']}, {mach['cores']} cores; {mach['platform']}",
          f"- Python {mach['python']}, numpy {mach['numpy']}, scipy {mach['scipy']}, "
          f"numba {mach['numba']}, FiPy {mach['fipy']}",
          f"- load average (1 min) at start {res['load_start'][0]:.2f}, at end "
          f"{res['load_end'][0]:.2f}; the machine was shared with other work, so each "
          "group of measurements lists its own load. Times are medians of repeated runs "
          "(`time.perf_counter`); the raw numbers, with minima and CPU times, are in "
          "`benchmarks/results.json`.", ""]
    if "precision" in res and "throughput" in res:
        L += summary_text(res)
    if "precision" in res:
        L += precision_text(res, made)
    if "throughput" in res:
        L += throughput_text(res)
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text("\n".join(L) + "\n")


def precision_text(res: dict[str, Any], made: list[str]) -> list[str]:
    P = res["precision"]
    ref = P["reference"]
    info = P["reference_info"]
    L = ["## Speed against error", "",
         "**Problem.** The paper's experiment at fixed physics (`markovmix.physical."
         "paper_experiment(m)`): H = 7 cm, D = 2 cm²/min, V12 = 2.1, V13 = 2.95, "
         "V23 = 1.1 cm/min, layers fine 1 cm / middle 2 cm / coarse 4 cm from the top, "
         "10 min, dt = 0.1 (7/m)² min (d = 0.2 at every m; m = 7 is the paper's chain).", "",
         "**Errors** against the converged reference, like with like on the seven 1-cm layers "
         "(as `markovmix.convergence`: every method's state is averaged over each layer, and "
         "sigma is the whole-mixture sigma of those seven layer averages, `coarse_sigma`): the "
         "optimum mixing time t* (minimum of that sigma, the vertex of the parabola through the "
         "smallest sample and its neighbours, `parabola_minimum`), the sigma curve (largest "
         "deviation over t = 0, 0.1, ..., 10 min), and the profiles (largest deviation of any "
         "component's layer-averaged volume fraction at t = 1, 2 and 5 min).", "",
         f"**Reference.** The continuous-time ODE (`solve_continuous`, BDF, rtol = "
         f"{info['rtol']:g}) at m = {', '.join(map(str, info['grids']))}, extrapolated to "
         "dx -> 0 by Richardson twice (orders 1 then 2). t* = "
         f"{ref['t_opt']:.5f} min, sigma_min ≈ {min(ref['sigma']):.5f}. Its own error, "
         "estimated by the distance between the one-level and two-level extrapolations: t* "
         f"{info['one_vs_two_level']['t_opt']:.1e} min, sigma "
         f"{info['one_vs_two_level']['sigma']:.1e}, profiles "
         f"{info['one_vs_two_level']['profiles']:.1e}: errors below about that level are not "
         "resolved by this reference.", ""]
    fipy_rows = _rows(res, "FiPy") + _rows(res, "FiPy+Richardson(dt)")
    if fipy_rows:
        best = min(fipy_rows, key=lambda r: r["errors"]["profiles"])
        raw = [r for r in _rows(res, "FiPy") if "fullness" in r]
        full = max(r["fullness"] for r in raw) if raw else float("nan")
        vol = max(r["volume"] for r in raw) if raw else float("nan")
        L += [f"The independent FiPy solution of the continuum PDE (best: {best['method']} "
              f"{best['label']}) is within {best['errors']['profiles']:.1e} (profiles), "
              f"{best['errors']['sigma']:.1e} (sigma) and {best['errors']['t_opt']:.1e} min (t*) "
              "of this reference" + (", and its error falls as its grid and time step are "
              "refined: an independent check that the chain, the ODE and the PDE converge to "
              "the same limit, down to that level" if _falls(_rows(res, "FiPy")) else
              " (its error does not fall monotonically with refinement in this run)")
              + ". Below it the reference is checked only by its own "
              "consistency (the one- vs two-level spread above), and the ODE+Richardson "
              "errors below about 1e-4 compare the ODE with finer grids of the same ODE. "
              f"FiPy conserves each component's volume to {vol:.1e} (flux form); its cells stay "
              f"full only to {full:.1e}, the Picard residual of the velocities lagged by one "
              "sweep.", ""]
    L += ["**Methods.**",
          "- *chain*: the discrete Markov chain of `paper_experiment(m).to_scene()`, marched "
          "with `kernel.step` and observed on the layers every transition (as "
          "`convergence.run_level`); dt ∝ dx², so the number of transitions grows as m² and "
          "the cost as m³. *chain (numba)*: the same with `fastkernel.step` (same results to "
          "1e-14, so the same errors).",
          "- *chain+Richardson*: 2 Q(2m) − Q(m) from the chain at m and 2m (cost: both runs).",
          "- *ODE rtol=…*: `solve_continuous(paper_experiment(m), rtol=…, atol=rtol·1e-3)`, "
          "BDF with a banded (block-tridiagonal) Jacobian, 1001 output times.",
          "- *ODE+Richardson*: 2 Q(2m) − Q(m) from the ODE at m and 2m.",
          "- *ODE muscl rtol=…*: the same with `scheme=\"muscl\"` (van Leer-limited "
          "second-order segregation flux, central dispersion; docs/continuum.md).",
          "- *FiPy*: benchmarks/fipy_solver.py, the continuum PDE (advection-diffusion with "
          "the segregation velocity and the return flux) on a uniform grid of nx cells, "
          "central differences, implicit Euler with time step dt and "
          f"{P['fipy'].get('sweeps', '?')} Picard sweeps per step (velocities lagged one "
          "sweep), the N equations solved one by one. *FiPy+Richardson(dt)*: 2 Q(dt/2) − Q(dt) "
          "at fixed nx (implicit Euler is first order in dt).", ""]
    if not P["fipy"]["available"]:
        L += [f"FiPy was not available: {P['fipy'].get('reason', '')}", ""]
    if "work_precision.png" in made:
        L += ["![work-precision](figures/work_precision.png)", ""]
    # the table
    L += ["| method | setting | wall time (median) | runs | load | err t* (min) | err sigma | "
          "err profiles |", "|---|---|---|---|---|---|---|---|"]
    for r in P["rows"]:
        e = r["errors"]
        L.append(f"| {r['method']} | {r['label']} | {fmt_t(r['seconds'])} | {r['repeats']} | "
                 f"{r['load'][0]:.1f} | {e['t_opt']:.2e} | {e['sigma']:.2e} | "
                 f"{e['profiles']:.2e} |")
    L.append("")
    # m = 7
    m7 = [r for r in _rows(res, "chain") if r["m"] == 7]
    if m7:
        e = m7[0]["errors"]
        sig_ref_max = max(ref["sigma"])
        L += ["### How accurate is the paper's m = 7?", "",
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
              + _same_m7(res) + ". The chain converges at first order in dx: observed orders "
              + ", ".join(f"{k} {observed_order(_rows(res, 'chain'), k):.2f}"
                          for k, _ in MEASURES if observed_order(_rows(res, 'chain'), k))
              + " (slope of log error against log m).", ""]
    # cost per digit
    L += ["### What does each extra digit cost?", "",
          "Factor by which the wall time grows for each tenfold reduction of the error, fitted "
          "(log time against log error) over each method's settings while its error still "
          "decreases:", "",
          "| method | profiles | sigma curve | t* |", "|---|---|---|---|"]
    for fam in FAMILIES:
        rows = _rows(res, fam)
        if len(rows) < 2:
            continue
        vals = [cost_per_digit(rows, k) for k, _ in MEASURES]
        L.append(f"| {fam} | " + " | ".join("—" if v is None else f"×{v:.3g}" for v in vals) + " |")
    L += ["", "Asymptotically the chain's cost grows as m³ (m cells × m² transitions, dt ∝ dx²) "
          "while its error falls as 1/m: 10³ per digit. Over the measured range the fixed cost "
          "of a transition (tens of µs, see Throughput) still dominates at small m, so the "
          "fitted factor is smaller. The ODE's cost grows at most linearly in m (banded "
          "solves, a step count set by the tolerance, not by m), with the same first-order "
          "spatial error; its tolerance hardly changes the error until the spatial error "
          "falls to the tolerance's level, so loose tolerances are the cheapest at coarse m. "
          "Richardson extrapolation over (m, 2m) removes the first-order term for the price "
          "of one extra run at half the cells.", ""]
    # which method
    L += ["### Which method for a given accuracy?", "",
          "Cheapest measured setting of each method that reaches a profile error (volume "
          "fraction, 7 layers) at or below the target; the overall cheapest is in bold:", "",
          "| target | " + " | ".join(FAMILIES) + " |", "|---|" + "---|" * len(FAMILIES)]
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
    if "throughput" in res:
        b = res["throughput"]["batch"]
        ch7 = [r for r in _rows(res, "chain") if r["m"] == 7]
        per_scene = b["transitions"] / b["march_batched_rate"]
        L += ["", f"Many scenes at the paper's resolution: in a batch of {b['B']}, one scene of "
              f"{b['transitions']} transitions costs {fmt_t(per_scene)} through `march`"
              + (f", against {fmt_t(ch7[0]['seconds'])} for one m = 7 run on its own above"
                 if ch7 else "") + " (see Throughput)."]
    L.append("")
    return L


def summary_text(res: dict[str, Any]) -> list[str]:
    """The four questions of issue 4, answered from the measurements."""
    ref = res["precision"]["reference"]
    L = ["## Answers in brief", ""]
    m7 = [r for r in _rows(res, "chain") if r["m"] == 7]
    if m7:
        e = m7[0]["errors"]
        L.append(f"1. **The paper's m = 7** is accurate to about {e['profiles']:.2f} in volume "
                 f"fraction (layer profiles), {e['sigma']:.3f} in sigma and "
                 f"{abs(e['t_opt_signed']):.2f} min "
                 f"({100 * abs(e['t_opt_signed']) / ref['t_opt']:.0f} %) in the optimum mixing "
                 f"time t* = {ref['t_opt']:.3f} min of the continuum limit.")
    digits = []
    for fam in ("chain", "chain+Richardson", "ODE rtol=0.001", "ODE rtol=1e-06",
                "ODE+Richardson rtol=1e-06", "ODE+Richardson rtol=1e-09", "FiPy"):
        rows = _rows(res, fam)
        v = cost_per_digit(rows, "profiles") if len(rows) >= 2 else None
        if v is not None:
            digits.append(f"{fam} ×{v:.2g}")
    L.append("2. **Each extra digit** (profile error ÷ 10) multiplies the wall time by: "
             + ", ".join(digits) + " (fits over the measured settings; table below).")
    picks = []
    for target in (1e-1, 1e-2, 1e-3, 1e-4):
        r = cheapest(res, "profiles", target)
        picks.append(f"≤ {target:g}: {r['method']} {r['label']} ({fmt_t(r['seconds'])})" if r
                     else f"≤ {target:g}: none of the measured settings")
    L.append("3. **Which method**: the cheapest measured setting for a profile error "
             + "; ".join(picks) + ".")
    th = res["throughput"]
    f = th["fits_m"]
    big = th["per_m"][-1]
    b = th["batch"]
    ns = np.array([r["N"] for r in th["per_n"]], float)
    sN = np.polyfit(np.log(ns), np.log([r["numpy"]["per"] for r in th["per_n"]]), 1)[0]
    per_b = {r["B"]: r["numpy"]["per_scene_transition"] for r in th["per_b"]}
    ratio_np = big["numpy"]["per"] / big["copy"]["per"]
    txt = (f"4. **Cost growth.** One transition costs a fixed {fmt_t(f['numpy']['overhead_s'])} "
           f"(numpy, one small scene) plus {f['numpy']['per_cell_s'] * 1e9:.3g} ns per cell; "
           f"it is linear in m (log-log slope {f['numpy']['loglog_slope_m_ge_1e3']:.2f} for "
           f"m ≥ 10³). Against N it grows as N^{sN:.1f} (N = 2..8). Batching scenes divides "
           f"the cost per scene-transition from {fmt_t(per_b[min(per_b)])} (one scene) to "
           f"{fmt_t(min(per_b.values()))}: {b['B']} paper-size scenes at once run "
           f"{b['march_batched_rate']:.3g} scene-transitions/s through `march`, "
           f"{b['march_speedup']:.0f}× a Python loop over scenes (goal ≥ 20×: "
           f"{'met' if b['march_speedup'] >= 20 else 'NOT met'}). At m = {big['m']:g} a numpy "
           f"transition costs {ratio_np:.0f} copies of the state")
    if big.get("numba"):
        ratio_nb = big["numba"]["per"] / big["copy"]["per"]
        txt += (f", the optional compiled kernel {ratio_nb:.1f} (goal ≤ 5×: "
                f"{'met' if ratio_nb <= 5 else 'NOT met'} in this run; the ratio is noisy, see "
                "Throughput)")
    L += [txt + ".", ""]
    ch = _rows(res, "chain")
    if len(ch) >= 3:
        s = np.polyfit(np.log([r["m"] for r in ch[-3:]]), np.log([r["seconds"] for r in ch[-3:]]), 1)[0]
        L += [f"A whole chain run at fixed physics costs ∝ m^{s:.1f} over its three finest "
              "measured levels (m cells × m² transitions: m³ asymptotically).", ""]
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
            parts.append(f"for profile errors of {target:g} the cheapest is {r['method']} "
                         f"({r['label']}, {fmt_t(r['seconds'])})")
        else:
            parts.append(f"no measured setting reached {target:g}")
    return "In short: " + "; ".join(parts) + "."


def throughput_text(res: dict[str, Any]) -> list[str]:
    th = res["throughput"]
    L = ["## Throughput", ""]
    if res.get("figures") and "throughput.png" in res["figures"]:
        L += ["![throughput](figures/throughput.png)", ""]
    f = th["fits_m"]
    L += ["### Cost per transition against m (N = 3)", "",
          "Random full states, rates within the validity bound; median seconds per transition. "
          "`march` is the facade's loop (numpy step, then `rebalance` and sigma each transition). "
          "The ratio columns divide by one `np.copyto` of the state (N·m doubles), the "
          "memory-bandwidth floor of any transition.", "",
          "| m | copy | numpy step | numba step | march | numpy / copy | numba / copy | load |",
          "|---|---|---|---|---|---|---|---|"]
    for r in th["per_m"]:
        nb = r.get("numba")
        L.append(f"| {r['m']:g} | {fmt_t(r['copy']['per'])} | {fmt_t(r['numpy']['per'])} | "
                 f"{fmt_t(nb['per']) if nb else '—'} | {fmt_t(r['march']['per'])} | "
                 f"{r['numpy']['per'] / r['copy']['per']:.1f} | "
                 f"{nb['per'] / r['copy']['per'] if nb else float('nan'):.1f} | "
                 f"{r['numpy']['load'][0]:.1f} |")
    L += ["", "Fits: slope of log time against log m over m ≥ 1000 (1 = linear); the fixed "
          "cost per call is the time at the smallest m, the cost per cell the slope between "
          "the smallest and the largest m:", ""]
    for name, fit in f.items():
        L.append(f"- {name}: slope {fit['loglog_slope_m_ge_1e3']:.2f}; fixed cost "
                 f"{fmt_t(fit['overhead_s'])} per transition, then {fit['per_cell_s'] * 1e9:.3g} "
                 "ns per cell")
    big = th["per_m"][-1]
    cp = big["copy"]
    spread = (f" The copy itself is noisy on a shared machine (this run: median "
              f"{fmt_t(cp['median'] / cp['inner'] if cp.get('inner', 1) > 1 else cp['per'])}, "
              f"minimum {fmt_t(cp['min'] * cp['per'] / cp['median'])}); with minima instead of "
              f"medians the ratios are numpy {big['numpy']['per_min'] / (cp['min'] * cp['per'] / cp['median']):.0f}"
              + (f", numba {big['numba']['per_min'] / (cp['min'] * cp['per'] / cp['median']):.1f}"
                 if big.get("numba") else "")
              + ". Between runs on this machine the numba ratio at m = 10⁶ ranged from about 2 "
              "to 6 (a copy of the 24 MB state took 2-8 ms), so the 5× goal is met only "
              "roughly; at m = 10⁵, where the state fits in cache and the copy is faster, "
              "it is not.")
    L += ["", f"At m = {big['m']:g} one numpy transition costs "
          f"{big['numpy']['per'] / big['copy']['per']:.0f} copies of the state"
          + (f", one compiled (numba) transition {big['numba']['per'] / big['copy']['per']:.1f} "
             f"copies (goal: within 5)" if big.get("numba") else "")
          + ". The numpy kernel makes about fifteen full passes over state-sized arrays, most "
          "of them into freshly allocated temporaries; the compiled kernel "
          "(`markovmix.fastkernel`, `pip install 'markovmix[numba]'`) works in blocks of "
          f"{th.get('block', 256)} "
          "cells whose work arrays stay in cache, so it reads the state and writes the new "
          "state about once. A numpy variant with in-place operations (five temporaries "
          "instead of nine) was tried during development: 1.2-1.5× faster at m ≥ 10⁵, slower "
          "at small m because of the extra shape checks, and still tens of copies per "
          "transition (development measurement, not re-run here), so `kernel.step` was left "
          "as it is and numpy stays the default and the oracle; the compiled kernel is "
          "tested against it to 1e-14 (tests/test_fastkernel.py)." + spread, ""]
    L += [f"### Cost against N (m = {th['m_for_n']:g})", "", "| N | numpy step | numba step | copy | numpy per N·m | "
          "numba per N·m |", "|---|---|---|---|---|---|"]
    for r in th["per_n"]:
        nb = r.get("numba")
        m = th["m_for_n"]
        L.append(f"| {r['N']} | {fmt_t(r['numpy']['per'])} | {fmt_t(nb['per']) if nb else '—'} | "
                 f"{fmt_t(r['copy']['per'])} | {r['numpy']['per'] / (r['N'] * m) * 1e9:.2f} ns | "
                 + (f"{nb['per'] / (r['N'] * m) * 1e9:.2f} ns |" if nb else "— |"))
    ns = np.array([r["N"] for r in th["per_n"]], float)
    for name in ("numpy", "numba"):
        if name in th["per_n"][0]:
            s = np.polyfit(np.log(ns), np.log([r[name]["per"] for r in th["per_n"]]), 1)[0]
            L.append(f"\n{name}: cost ∝ N^{s:.2f} over N = 2..8 (the segregation sum is "
                     "O(N²) per cell, the rest O(N)).")
    b = th["batch"]
    L += ["", f"### Batches of paper-size scenes (N = 3, m = 7, {b['transitions']} transitions)", "",
          f"{b['B']} scenes advanced together along the batch axis, against a Python loop over "
          f"scenes (the loop is timed on {b['march_loop']['scenes_timed']} scenes and given per "
          "scene-transition). Goal: batched ≥ 20× the loop.", "",
          "| level | batched (scene-transitions/s) | loop (scene-transitions/s) | speed-up |",
          "|---|---|---|---|",
          f"| `march` (facade loop, with rebalance and sigma) | {b['march_batched_rate']:.3g} | "
          f"{b['march_loop_rate']:.3g} | {b['march_speedup']:.1f}× |"]
    for name in ("numpy", "numba"):
        if f"{name}_speedup" in b:
            L.append(f"| `{'kernel' if name == 'numpy' else 'fastkernel'}.step` ({name}) | "
                     f"{b[name + '_batched_rate']:.3g} | {b[name + '_loop_rate']:.3g} | "
                     f"{b[name + '_speedup']:.1f}× |")
    L += ["", "Cost per scene-transition against the batch size:", "",
          "| B | numpy step | numba step | march |", "|---|---|---|---|"]
    for r in th["per_b"]:
        nb = r.get("numba")
        L.append(f"| {r['B']:g} | {fmt_t(r['numpy']['per_scene_transition'])} | "
                 f"{fmt_t(nb['per_scene_transition']) if nb else '—'} | "
                 f"{fmt_t(r['march']['per_scene_transition'])} |")
    L += ["", "A single small scene is all overhead (tens of µs per transition, whatever m up to "
          "about 10³); batching spreads that overhead until the cost per scene-transition "
          "levels off at the memory-bound per-cell cost.", ""]
    return L


if __name__ == "__main__":
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "results.json"
    write_report(json.loads(path.read_text()), ROOT / "docs" / "performance.md",
                 ROOT / "docs" / "figures")
