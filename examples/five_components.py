"""A five-component mixture declared in code, and the same mixture read from JSON.

Five size fractions, from the one that sinks most ("dust") to the one that rises
most ("gravel"), start in layers in the order opposite to segregation (the finest
on top). The rate at which fraction a sinks into pure fraction b grows with the
size difference: nu[a][b] = 0.06 (b - a). With d = 0.15 the whole mixture passes
through a best-mixed state and then segregates.

The same scene is in examples/five_components.json; loading it with
markovmix.load_scene gives a Scene equal to the one built here, and identical
results (bit for bit).

Run:  python examples/five_components.py [--output-dir DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from markovmix import Component, Scene, load_scene, simulate

HERE = Path(__file__).resolve().parent
NAMES = ["dust", "sand", "grit", "pebble", "gravel"]
N, M = len(NAMES), 10


def build_scene() -> Scene:
    """The five-component scene, written out in Python."""
    rates = [[0.06 * (b - a) if b > a else 0.0 for b in range(N)] for a in range(N)]
    # two cells per component, the finest on top
    state = [[1.0 if j // 2 == a else 0.0 for j in range(M)] for a in range(N)]
    return Scene(
        name="five-components",
        description="Five size fractions layered finest on top; nu[a][b] = 0.06 (b - a), d = 0.15.",
        components=[Component(name=n) for n in NAMES],
        segregation_rates=rates,
        dispersion=0.15,
        initial_state=state,
        steps=400,
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output-dir", type=Path, default=Path("five_components_output"))
    ap.add_argument("--no-figures", action="store_true", help="skip the figures (no matplotlib)")
    args = ap.parse_args(argv)

    in_code = build_scene()
    from_json = load_scene(HERE / "five_components.json")
    print(f"scene built in code equals the JSON scene: {in_code == from_json}")

    a = simulate(in_code, store_states=True)
    b = simulate(from_json, store_states=True)
    same = (
        np.array_equal(a.states, b.states)
        and np.array_equal(a.sigma, b.sigma)
        and a.optimum == b.optimum
    )
    print(f"identical results from code and JSON: {same}")
    print(a.summary())
    print(f"component optima (transitions): {a.optimum_components}")

    if not args.no_figures:
        from markovmix.plot import figures, save_figures

        args.output_dir.mkdir(parents=True, exist_ok=True)
        for path in save_figures(figures(a), args.output_dir, "png"):
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
