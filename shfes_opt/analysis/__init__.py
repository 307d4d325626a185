"""Evaluation of the flywheel's closed loop (above :mod:`shfes_opt.system.closedloop`; the plant-agnostic tools it uses
are in :mod:`shfes_opt.numerics`).

- :mod:`.metrics`: per-speed metrics (poles, damping, sensitivity peaks, harmonic amplitudes under runout and
  imbalance, the exact-eddy verdict) and the closed-loop report of ``shfes-analyze``.
- :mod:`.check`: the pole-margin check over a speed range (``shfes-check``, the tuner's re-verification, the
  schedule's verification).
- :mod:`.sweep`: the sweep result folders of ``shfes-analyze --sweep``.
"""
