"""The engine: the transition on plain arrays, and the one loop that marches it.

- :mod:`~markovmix.engine.kernel`: the transition in numpy, with the one interface-flux
  formula (the readable oracle);
- :mod:`~markovmix.engine.reference`: the paper's equations term by term (the oracle of the
  kernel; never optimised);
- :mod:`~markovmix.engine.compiled`: the compiled backend (numba);
- :mod:`~markovmix.engine.march`: :func:`march`, the only loop over transitions, with its
  backends, observers, substeps, validity checks and progress.

The engine knows arrays, not scenes: the layers above compile a scene and ask it to march.
"""
