"""Studies of many scenes: sweeps over field values, loading designs, and the uncertainty
of a predicted mixing time. Every member runs through the engine in batches.

- :mod:`~markovmix.studies.points`: what varies (:class:`~markovmix.studies.points.Vary`)
  and the points: a grid of values, or random points in ranges;
- :mod:`~markovmix.studies.members`: every member validated and compiled, as arrays
  (through :func:`markovmix.scene.batch.compile_variants` where it can);
- :mod:`~markovmix.studies.runner`: chunks, tasks and the rows they give back;
  :mod:`~markovmix.studies.optima` the optima of many curves at once;
  :mod:`~markovmix.studies.executors` where the chunks run;
- :mod:`~markovmix.studies.table`: the table of a sweep and its files;
- :mod:`~markovmix.studies.sweep`, :mod:`~markovmix.studies.design`,
  :mod:`~markovmix.studies.uncertainty`: the three entry points.
"""
