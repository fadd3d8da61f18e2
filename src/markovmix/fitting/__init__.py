"""Fits of a scene to measurements.

- :mod:`~markovmix.fitting.data`: measured profiles, read and checked;
- :mod:`~markovmix.fitting.parameters`: the names of free parameters and their boxes;
- :mod:`~markovmix.fitting.model`: the model a fit evaluates, with its Jacobian;
- :mod:`~markovmix.fitting.chain`: the fit of a chain scene (:func:`fit`);
- :mod:`~markovmix.fitting.physical`: fits in physical units (:func:`fit_physical`);
- :mod:`~markovmix.fitting.synthetic`, :mod:`~markovmix.fitting.thin_layer`: synthetic
  data and the thin-layer estimates of a segregation velocity.
"""
