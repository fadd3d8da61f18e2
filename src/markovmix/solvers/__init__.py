"""Answers for one scene.

- :mod:`~markovmix.solvers.chain`: the chain marched, :func:`simulate` and
  :func:`simulate_batch`;
- :mod:`~markovmix.solvers.continuous`: the continuous-time limit, a stiff ODE;
- :mod:`~markovmix.solvers.steady`: the asymptotic state, solved for directly;
- :mod:`~markovmix.solvers.convergence`: the chain and the continuum at fixed physics on
  refined grids.
"""
