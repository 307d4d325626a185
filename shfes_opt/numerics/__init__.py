"""Linear analysis on numpy state-space matrices (plant-agnostic; the flywheel loop's analysis built on it is
:mod:`shfes_opt.analysis`).

- :mod:`.poles`: the pole sort order, the damping ratio and the cut between vibration and branch-cut poles.
- :mod:`.modal`: symmetry blocks of A, modal sums (frequency responses) and diagonal (sensitivity) peaks.
- :mod:`.margins`: loop-at-a-time gain and phase margins.
- :mod:`.iso14839`: ISO 14839-3 evaluation zones for the peak sensitivity.
- :mod:`.campbell`: closed-loop eigenvalue sweeps over speed (whirl direction, Campbell and damping maps).
- :mod:`.vectfit`: vector fitting of a sampled frequency response.
- :mod:`.parallel`: BLAS threads.
"""
