"""Coverage of the fit's standard errors over many noise seeds (docs/fitting.md).

The paper-experiment scene, synthetic photographs every 30 s (5 transitions) for 6 min, noise
sd 0.03; for each seed the fit's (fitted - true) / se is recorded. Prints, per setup, the share
of seeds whose +-1 se and +-1.96 se intervals cover the truth, and the mean and standard
deviation of (fitted - true) / se (0 and 1 if the errors are honest).

Usage: python benchmarks/fit_coverage.py [N_SEEDS]   (default 100, seeds 1000..)
"""

import sys
import time

import numpy as np

from markovmix import load_scene
from markovmix.fit import fit, synthesize

TRUTH = {"dispersion": 0.2, "segregation_rates[0][1]": 0.21,
         "segregation_rates[0][2]": 0.295, "segregation_rates[1][2]": 0.11}


def main(n_seeds: int) -> None:
    scene = load_scene("paper-experiment")
    for free, with_sd in [(["dispersion"], True), (["dispersion"], False),
                          (["dispersion", "segregation_rates"], True)]:
        z = []
        t0 = time.perf_counter()
        for s in range(n_seeds):
            data = synthesize(scene, range(5, 61, 5), sd=0.03, rng=np.random.default_rng(1000 + s),
                              with_sd=with_sd)
            r = fit(scene, data, free)
            z.append([(r.parameters[k] - TRUTH[k]) / r.standard_errors[k] for k in r.parameters])
        z = np.array(z)
        dt = (time.perf_counter() - t0) / n_seeds
        print(f"free {free}, sd column {with_sd}: {dt * 1e3:.0f} ms per fit")
        for i, name in enumerate(r.parameters):
            print(f"  {name}: 1-se coverage {np.mean(abs(z[:, i]) < 1):.2f}, 1.96-se coverage "
                  f"{np.mean(abs(z[:, i]) < 1.96):.2f}, z mean {z[:, i].mean():+.2f} "
                  f"sd {z[:, i].std():.2f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100)
