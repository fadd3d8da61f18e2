"""Results: one shape for every kind, the chain's result, and its file formats.

- :mod:`~markovmix.results.base`: what every result has (time, states, final state,
  status, message, ``to_dict``, ``summary``, the notebook views) and the optimum
  vocabulary;
- :mod:`~markovmix.results.chain`: :class:`Result`, what a run of the chain produced;
- :mod:`~markovmix.results.export`: JSON, CSV, NPZ, pandas and xarray forms of a result.
"""
