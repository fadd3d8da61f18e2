"""Fits of a scene to measurements.

- :mod:`~markovmix.fitting.data`: measured profiles, read and checked;
- :mod:`~markovmix.fitting.parameters`: the names of a chain fit's free parameters and
  their boxes; :mod:`~markovmix.fitting.physical_parameters`: those of a physical fit;
- :mod:`~markovmix.fitting.model`: the model a chain fit evaluates, with its Jacobian and
  the linearised covariance;
- :mod:`~markovmix.fitting.chain`: the fit of a chain scene (:func:`fit`);
- :mod:`~markovmix.fitting.physical`: fits in physical units (:func:`fit_physical`), on
  :mod:`~markovmix.fitting.experiments` (each experiment's model and time step),
  :mod:`~markovmix.fitting.global_model` (all of them as one least-squares problem),
  :mod:`~markovmix.fitting.intervals` (linearised and profile-likelihood intervals) and
  :mod:`~markovmix.fitting.optimum` (the optimum mixing time and its interval);
- :mod:`~markovmix.fitting.zero_rates`: free rates whose best value is zero under the
  proportional rule, where the model jumps (both fits);
- :mod:`~markovmix.fitting.refine`: fits converged in the grid (``cells="auto"``),
  Richardson's extrapolation and the discretization error;
- :mod:`~markovmix.fitting.result`: what a fit found, one shape for both fits;
- :mod:`~markovmix.fitting.synthetic`, :mod:`~markovmix.fitting.thin_layer`: synthetic
  data and the thin-layer estimates of a segregation velocity.
"""
