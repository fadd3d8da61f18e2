"""Mixing quality: pure functions of the sigma curves and the components' mean contents.

- :mod:`~markovmix.measures.observables`: sigma, RSD, Danckwerts' intensity, Lacey's
  index, the optimum and its window, specs and compromises;
- :mod:`~markovmix.measures.quality`: a run seen through one measure (:class:`Quality`).
"""
