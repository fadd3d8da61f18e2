"""Coverage of the fit's uncertainties over many noise seeds, and the physical fit's
model figures (docs/fitting.md).

``chain`` (default): the paper-experiment scene, synthetic photographs every 30 s (5
transitions) for 6 min, noise sd 0.03; for each seed the fit's (fitted - true) / se is
recorded. Prints, per setup, the share of seeds whose +-1 se and +-1.96 se intervals cover
the truth, and the mean and standard deviation of (fitted - true) / se (0 and 1 if the
errors are honest).

``physical``: the physical fit of a 10 cm bed of fine over coarse (D = 1.2 cm^2/min, V =
2.0 cm/min) photographed every 30 s for 5 min as 10 layers, noise sd 0.03, D and V free,
with and without an sd column, and a small-data setup (4 photographs, 3 layers, sd 0.06)
where the model is less linear in its parameters. Prints the share of seeds whose 95 %
linearised and 95 % profile-likelihood intervals contain the truth (0.95 if honest; with
N seeds the share itself has a standard error of about sqrt(0.05 0.95 / N)).

``models``: on the paper's experiment (physical scene, 7 cells, dt 0.1 min, D = 2
cm^2/min; the chain's photographs every 30 s for 6 min, 5 repeats, sd 0.03, seed 2017, and
noise-free) the fitted D with the chain at 7 cells, the continuous model at 7 cells and at
28 cells; and the error linear interpolation between transitions adds (off-grid times
against the continuum, next to the chain's own error at its transitions).

``physical-linear [N_SEEDS [FIRST_SEED]]``: the first physical setup, linearised intervals
and the optimum time's sampled interval only, seeds FIRST_SEED.. (default 2000)

``physical-profile [N_SEEDS [FIRST_SEED]]``: the first physical setup with both kinds of
interval (about 1.5 s per seed).

``physical-check [N_SEEDS [FIRST_SEED]]``: the first physical setup against the exact
linear-regression answer (the Jacobian at the truth): the estimates' scatter over the seeds
against their standard errors, how far the fit is from the linear estimate, the gradient at
its end, chi2 at the truth and at the fit, and the optimum time's interval from the delta
method beside the sampled one.

``physical-normalised [N_SEEDS [FIRST_SEED]]``: the first setup with every layer normalised
to sum to 1 (coarse = 1 - fine), fitted with both components' rows and with the fine rows
only: what data with N - 1 independent rows per layer do to the linearised intervals.

``physical-small [N_SEEDS [FIRST_SEED]]``: the same for the small-data setup (4
photographs, 3 layers, 24 points) with and without an sd column: without one the
intervals take Student's t with 22 dof, 5.8 % wider than the normal quantile.

``physical-spread [N_SEEDS [FIRST_SEED]]``: the first physical setup fitted from the truth:
the estimates' scatter over the seeds against the reported errors.

``paper-rates``: the paper's experiment (as in ``models``, with noise) with D and the three
velocities free: both kinds of interval where V12 and V13 are strongly correlated.

Usage:
    python benchmarks/fit_coverage.py \
        [chain|physical|physical-linear|physical-profile|physical-check|physical-small|
         physical-normalised|physical-spread|
         paper-rates|models] \
        [N_SEEDS [FIRST_SEED]]
(default chain 100, seeds 1000..)
"""

import sys
import time

import numpy as np

from markovmix import fit, load_scene, synthesize

TRUTH = {
    "dispersion": 0.2,
    "segregation_rates[0][1]": 0.21,
    "segregation_rates[0][2]": 0.295,
    "segregation_rates[1][2]": 0.11,
}


def main(n_seeds: int) -> None:
    scene = load_scene("paper-experiment")
    for free, with_sd in [
        (["dispersion"], True),
        (["dispersion"], False),
        (["dispersion", "segregation_rates"], True),
    ]:
        z = []
        t0 = time.perf_counter()
        for s in range(n_seeds):
            data = synthesize(
                scene,
                range(5, 61, 5),
                sd=0.03,
                seed=1000 + s,
                with_sd=with_sd,
            )
            r = fit(scene, data, free)
            z.append([(r.parameters[k] - TRUTH[k]) / r.standard_errors[k] for k in r.parameters])
        z = np.array(z)
        dt = (time.perf_counter() - t0) / n_seeds
        print(f"free {free}, sd column {with_sd}: {dt * 1e3:.0f} ms per fit")
        for i, name in enumerate(r.parameters):
            print(
                f"  {name}: 1-se coverage {np.mean(abs(z[:, i]) < 1):.2f}, 1.96-se coverage "
                f"{np.mean(abs(z[:, i]) < 1.96):.2f}, z mean {z[:, i].mean():+.2f} "
                f"sd {z[:, i].std():.2f}"
            )


def physical_linear(n_seeds: int, first: int = 2000) -> None:
    """The first physical setup with linearised errors only (no profiles: cheap enough for
    many seeds), seeds first.., the fit started away from the truth."""
    physical(n_seeds, first=first, profile=False, setups=(0,))


def physical_profile(n_seeds: int, first: int = 2000) -> None:
    """The first physical setup with profile-likelihood and linearised intervals."""
    physical(n_seeds, first=first, profile=True, setups=(0,))


def physical_check(n_seeds: int, first: int = 2000) -> None:
    """The first physical setup against the linear-regression estimate
    ``x_lin = x_true - (J^T J)^-1 J^T r(x_true)``, exact for a model linear in D and V."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "t", Path(__file__).resolve().parent.parent / "tests" / "test_physfit.py"
    )
    t = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(t)
    from markovmix.fitting.experiments import Experiment
    from markovmix.fitting.global_model import GlobalModel
    from markovmix.fitting.optimum import smooth_minimum
    from markovmix.fitting.physical import fit_physical
    from markovmix.fitting.physical_parameters import resolve_physical_free
    from markovmix.fitting.synthetic import synthesize_physical

    truth, start = t.bed(), t.bed(D=0.6, V=1.2)
    xt = np.array([1.2, 2.0])
    times = np.arange(1, 11) * 0.5
    params = resolve_physical_free(start, t.FREE)
    rows = []
    for s in range(first, first + n_seeds):
        data = synthesize_physical(truth, times, sd=0.03, seed=np.random.default_rng(s))
        r = fit_physical([(start, data)], t.FREE, intervals=False)
        e = Experiment(
            start, data, params, m=10, model="chain", corner=(2.4, np.array([[0, 4.8], [0, 0]]))
        )
        gm = GlobalModel([e], np.zeros(2), np.array([2.4, 4.8]))
        if s == first:
            J = gm.jacobian(xt)
            C = np.linalg.inv(J.T @ J)
            tt, ss = e.sigma_curve(xt[None], truth.duration)
            t_true = smooth_minimum(tt, ss[0])
        r0 = gm.residuals(xt)
        x = np.array(list(r.parameters.values()))
        grad = gm.jacobian(x).T @ gm.residuals(x)
        h = 1e-3  # t_opt is smooth in D and V (the spline minimum): its gradient by differences
        tt, S = e.sigma_curve(x + np.array([[h, 0], [-h, 0], [0, h], [0, -h]]), truth.duration)
        to = [smooth_minimum(tt, q) for q in S]
        g = np.array([to[0] - to[1], to[2] - to[3]]) / (2 * h)
        a, b = r.optimum_time["interval"]
        rows.append(
            [*x, *(xt - C @ (J.T @ r0)), *r.standard_errors.values(), r0 @ r0]
            + [r.residual_norm**2, *np.abs(grad), r.optimum_time["mixture"]]
            + [np.sqrt(g @ r.covariance @ g), a <= t_true <= b]
        )
    R = np.array(rows)
    x, xl, se = R[:, 0:2], R[:, 2:4], R[:, 4:6]
    z = (x - xt) / se
    print(f"{n_seeds} seeds from {first}, 200 points, sd column (D, V):")
    print(f"  95 % linearised coverage {np.mean(abs(z) < 1.96, 0).round(3)}")
    print(
        f"  (fitted - true) / se: sd {z.std(0).round(3)}; the linear estimate's "
        f"{((xl - xt) / se).std(0).round(3)}"
    )
    print(f"  sd(fitted - linear estimate) / se {((x - xl) / se).std(0).round(3)}")
    print(f"  largest |gradient| at the fit's end {R[:, 8:10].max(0)}")
    print(
        f"  chi2 at the truth {R[:, 6].mean():.2f} (200 expected), at the fit "
        f"{R[:, 7].mean():.2f} (198)"
    )
    v, sdd = R[:, 10], R[:, 11]
    print(
        f"  optimum time {t_true:.4f} min: sd over the seeds {v.std():.4f}, delta-method sd "
        f"{sdd.mean():.4f}; coverage sampled {R[:, 12].mean():.3f}, t_hat +- 1.96 sd "
        f"{np.mean(abs(v - t_true) <= 1.96 * sdd):.3f}"
    )


def physical_normalised(n_seeds: int, first: int = 2000) -> None:
    """Layers normalised to sum to 1: both rows of a layer, or one component's rows."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "t", Path(__file__).resolve().parent.parent / "tests" / "test_physfit.py"
    )
    t = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(t)
    from markovmix.fitting.data import make_depth_measurements
    from markovmix.fitting.physical import fit_physical
    from markovmix.fitting.synthetic import synthesize_physical

    truth, start = t.bed(), t.bed(D=0.6, V=1.2)
    xt = np.array([1.2, 2.0])
    res: dict[str, list[np.ndarray]] = {"both components' rows": [], "fine rows only": []}
    for s in range(first, first + n_seeds):
        d = synthesize_physical(truth, np.arange(1, 11) * 0.5, sd=0.03, seed=s)
        i0, i1 = np.flatnonzero(d.component == 0), np.flatnonzero(d.component == 1)
        f = d.fraction.copy()
        f[i1] = 1 - f[i0]  # the rows come in the same (time, layer) order per component
        both = make_depth_measurements(truth, d.time, d.component, d.top, d.bottom, f, d.sd)
        fine = make_depth_measurements(
            truth, d.time[i0], d.component[i0], d.top[i0], d.bottom[i0], f[i0], d.sd[i0]
        )
        for key, data in (("both components' rows", both), ("fine rows only", fine)):
            r = fit_physical([(start, data)], t.FREE, intervals=False, n_samples=0)
            x = np.array(list(r.parameters.values()))
            res[key].append((x - xt) / np.array(list(r.standard_errors.values())))
    print(f"{n_seeds} seeds from {first}, layers normalised to sum to 1 (D, V):")
    for key, zs in res.items():
        z = np.array(zs)
        print(
            f"  {key}: 95 % linearised coverage {np.mean(abs(z) < 1.96, 0).round(3)}, "
            f"(fitted - true) / se sd {z.std(0).round(3)}"
        )


def physical_small(n_seeds: int, first: int = 2000) -> None:
    """The small-data setup with and without an sd column, linearised errors only."""
    physical(n_seeds, first=first, profile=False, setups=(2, 3))


def physical_spread(n_seeds: int, first: int = 2000) -> None:
    """The first physical setup fitted from the truth: the scatter of the estimates over the
    seeds against the reported standard errors, correlation and optimum-time spread."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "t", Path(__file__).resolve().parent.parent / "tests" / "test_physfit.py"
    )
    t = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(t)  # the tests' scene, so both measure the same thing
    from markovmix.fitting.physical import fit_physical
    from markovmix.fitting.synthetic import synthesize_physical

    truth = t.bed()
    est, cors, ses, tops = [], [], [], []
    for s in range(first, first + n_seeds):
        data = synthesize_physical(truth, np.arange(1, 11) * 0.5, sd=0.03, seed=s)
        r = fit_physical([(truth, data)], t.FREE, intervals=False)
        est.append(list(r.parameters.values()))
        cors.append(r.correlation[0, 1])
        ses.append(list(r.standard_errors.values()))
        iv = r.optimum_time["interval"]
        tops.append([r.optimum_time["mixture"], (iv[1] - iv[0]) / 3.92])
    est, tops = np.array(est), np.array(tops)
    print(f"{n_seeds} seeds from {first}, fits started at the truth (D 1.2, V 2.0):")
    print(
        f"  sd of the estimates over the seeds {est.std(0).round(4)}, mean reported standard "
        f"error {np.mean(ses, 0).round(4)}"
    )
    print(
        f"  correlation of the estimates over the seeds {np.corrcoef(est.T)[0, 1]:+.3f}, mean "
        f"reported {np.mean(cors):+.3f}"
    )
    print(
        f"  optimum time: sd over the seeds {tops[:, 0].std():.4f} min, mean sampled "
        f"half-width / 1.96 {tops[:, 1].mean():.4f} min"
    )


def physical(
    n_seeds: int, *, first: int = 1000, profile: bool = True, setups: tuple[int, ...] = (0, 1, 2)
) -> None:
    from markovmix.fitting.experiments import Experiment
    from markovmix.fitting.optimum import N_SAMPLES, smooth_minimum
    from markovmix.fitting.physical import fit_physical
    from markovmix.fitting.synthetic import synthesize_physical
    from markovmix.scene.physical import Layer, PhysicalScene
    from markovmix.scene.spec import Component

    def bed(D: float, V: float) -> PhysicalScene:
        return PhysicalScene(
            name="bed",
            components=[Component(name="fine"), Component(name="coarse")],
            height=10.0,
            cells=10,
            dispersion_coefficient=D,
            segregation_velocities=[[0.0, V], [0.0, 0.0]],
            dt=0.05,
            initial_layers=[
                Layer(component="fine", thickness=3.0),
                Layer(component="coarse", thickness=7.0),
            ],
            duration=5.0,
            time_unit="min",
            length_unit="cm",
        )

    truth, start = bed(1.2, 2.0), bed(0.6, 1.2)
    true = {"dispersion_coefficient": 1.2, "segregation_velocities[0][1]": 2.0}
    table = [
        (
            "10 photographs x 10 layers, sd 0.03, sd column",
            np.arange(1, 11) * 0.5,
            None,
            0.03,
            True,
        ),
        (
            "10 photographs x 10 layers, sd 0.03, no sd column",
            np.arange(1, 11) * 0.5,
            None,
            0.03,
            False,
        ),
        (
            "4 photographs x 3 layers, sd 0.06, sd column",
            [0.5, 1.0, 2.0, 4.0],
            [(0, 2), (2, 5), (5, 10)],
            0.06,
            True,
        ),
        (
            "4 photographs x 3 layers, sd 0.06, no sd column",
            [0.5, 1.0, 2.0, 4.0],
            [(0, 2), (2, 5), (5, 10)],
            0.06,
            False,
        ),
    ]
    for label, times, layers, sd, with_sd in (table[i] for i in setups):
        lin, pro, z, opt = [], [], [], []
        probe = synthesize_physical(truth, times, layers, sd=sd, seed=np.random.default_rng(0))
        e = Experiment(
            truth,
            probe,
            [],
            m=truth.cells,
            model="chain",
            corner=(1.2, np.array(truth.segregation_velocities)),
        )
        tt, ss = e.sigma_curve(np.empty((1, 0)), truth.duration)
        t_true = smooth_minimum(tt, ss[0])
        t0 = time.perf_counter()
        for s in range(n_seeds):
            data = synthesize_physical(truth, times, layers, sd=sd, seed=first + s, with_sd=with_sd)
            r = fit_physical(
                [(start, data)], list(true), intervals=profile, n_samples=2 if profile else None
            )
            if not profile:
                a, b = r.optimum_time["interval"]
                opt.append([a <= t_true <= b, r.optimum_time["mixture"], (b - a) / 3.92])
            lin.append(
                [r.linear_intervals[k][0] <= v <= r.linear_intervals[k][1] for k, v in true.items()]
            )
            pro.append([r.intervals[k][0] <= v <= r.intervals[k][1] for k, v in true.items()])
            z.append([(r.parameters[k] - v) / r.standard_errors[k] for k, v in true.items()])
        dt = (time.perf_counter() - t0) / n_seeds
        lin, pro, z = np.array(lin), np.array(pro), np.array(z)
        print(f"{label}: {n_seeds} seeds from {first}, {dt:.2f} s per fit")
        for i, k in enumerate(true):
            print(
                f"  {k}: 95 % linearised coverage {lin[:, i].mean():.3f}"
                + (f", 95 % profile coverage {pro[:, i].mean():.3f}" if profile else "")
                + f"; (fitted - true) / se mean {z[:, i].mean():+.3f} sd {z[:, i].std():.3f}"
            )
        if opt:
            o = np.array(opt)
            print(
                f"  optimum time {t_true:.4f} min (truth): inside the 95 % interval from "
                f"{N_SAMPLES['chain']} sampled parameter sets in {o[:, 0].mean():.3f} of the "
                f"seeds; estimates' sd over the seeds {o[:, 1].std():.4f} min, mean "
                f"half-width / 1.96 {o[:, 2].mean():.4f} min"
            )


def models() -> None:
    from markovmix.fitting.physical import fit_physical
    from markovmix.fitting.synthetic import synthesize_physical
    from markovmix.scene.physical import paper_experiment
    from markovmix.solvers.continuous import integrate

    truth = paper_experiment(7, duration=6.0)  # dt 0.1 min: d = 0.2 (the built-in scene)
    photos = np.arange(1, 13) * 0.5
    start = truth.replace(dispersion_coefficient=1.0)
    for label, sd in (("noise-free", 1e-6), ("sd 0.03, 5 repeats, seed 2017", 0.03)):
        data = synthesize_physical(truth, photos, sd=sd, seed=2017, repeats=1 if sd < 1e-3 else 5)
        print(f"paper experiment, {label}: fitted D (cm^2/min), truth the chain's D = 2")
        for model, cells in (("chain", 7), ("continuous", 7), ("continuous", 28)):
            t0 = time.perf_counter()
            r = fit_physical(
                [(start, data)], ["dispersion_coefficient"], model=model, cells=cells, n_samples=20
            )
            D, se = (
                r.parameters["dispersion_coefficient"],
                r.standard_errors["dispersion_coefficient"],
            )
            lo, hi = r.intervals["dispersion_coefficient"]
            print(
                f"  {model:10s} {cells:2d} cells: D = {D:.4f} +- {se:.2g} (95 % [{lo:.4f}, "
                f"{hi:.4f}]), optimum {r.optimum_time['mixture']:.3f} min; "
                f"{time.perf_counter() - t0:.1f} s"
            )
    # interpolation between transitions, on the model's own continuous path (the continuum
    # at the same cells): |linear interpolation of C at k dt, (k+1) dt - C(t)| half-way
    # between transitions, beside the chain's own error |chain(k dt) - C(k dt)|
    nu_rate, d_rate = truth.rates()
    for dt in (0.1, 0.05):
        grid = np.arange(0, int(round(6.0 / dt)) + 1) * dt
        mid = grid[:-1] + 0.5 * dt
        C, _ = integrate(
            truth.profile(),
            nu_rate,
            d_rate,
            np.sort(np.r_[grid, mid]),
            rtol=1e-10,
            atol=1e-12,
            rule=truth.rule,
        )
        Cg, Cm = C[0::2], C[1::2]
        interp = np.abs(0.5 * (Cg[:-1] + Cg[1:]) - Cm)
        sc = truth.replace(dt=dt)
        c = sc.to_scene()
        from markovmix.engine.march import Observe, march

        run = march(
            np.array(c.initial_state)[None],
            np.array(c.segregation_rates)[None],
            np.array([c.dispersion]),
            grid.size - 1,
            observe=Observe(sigma=False, states="all"),
        )
        chain = np.abs(run.states[:, 0] - Cg)
        late = grid[:-1] >= 1.0
        print(
            f"dt {dt} min: max |chain - continuum| at the transitions {chain.max():.4f} "
            f"(after 1 min {chain[1:][late].max():.4f}); interpolation error half-way "
            f"{interp.max():.4f} (after 1 min {interp[late].max():.4f})"
        )


def paper_rates() -> None:
    """The paper's experiment with D and the three velocities free (started away from the
    truth): the profile intervals beside the linearised ones where V12 and V13 correlate."""
    from markovmix.fitting.physical import fit_physical
    from markovmix.fitting.synthetic import synthesize_physical
    from markovmix.scene.physical import paper_experiment

    truth = paper_experiment(7, duration=6.0)
    data = synthesize_physical(truth, np.arange(1, 13) * 0.5, sd=0.03, seed=2017, repeats=5)
    start = truth.replace(
        dispersion_coefficient=1.0, segregation_velocities=[[0, 1.5, 2.0], [0, 0, 0.8], [0, 0, 0]]
    )
    t0 = time.perf_counter()
    r = fit_physical(
        [(start, data)], ["dispersion_coefficient", "segregation_velocities"], n_samples=100
    )
    print(r.summary())
    print(f"{time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    mode = sys.argv[1] if len(sys.argv) > 1 and not sys.argv[1].isdigit() else "chain"
    rest = [a for a in sys.argv[1:] if a.isdigit()]
    n = int(rest[0]) if rest else 100
    first = int(rest[1]) if len(rest) > 1 else 2000
    {
        "chain": lambda: main(n),
        "physical": lambda: physical(n),
        "paper-rates": paper_rates,
        "physical-linear": lambda: physical_linear(n, first),
        "physical-small": lambda: physical_small(n, first),
        "physical-check": lambda: physical_check(n, first),
        "physical-normalised": lambda: physical_normalised(n, first),
        "physical-profile": lambda: physical_profile(n, first),
        "physical-spread": lambda: physical_spread(n, first),
        "models": models,
    }[mode]()
