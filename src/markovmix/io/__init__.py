"""Files in and out, and the resources a run needs.

- :mod:`~markovmix.io.files`: reading what users give (regular files only, bounded sizes,
  strict JSON);
- :mod:`~markovmix.io.atomic`: the one writer every output goes through, all or nothing;
- :mod:`~markovmix.io.limits`: memory and number-range estimates made before work starts;
- :mod:`~markovmix.io.progress`: the progress bar of long runs.

Nothing here knows a scene or a result.
"""
