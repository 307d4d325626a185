"""Linear analysis on numpy state-space matrices (plant-agnostic; the flywheel loop's evaluation built on it is
:mod:`shfes_opt.analysis`).

- :mod:`.poles`: the pole sort order and the damping ratio.
- :mod:`.modal`: symmetry blocks of A, modal sums and diagonal peaks.
- :mod:`.freq`: frequency response, sensitivity peaks, harmonic (phasor) response.
- :mod:`.margins`: loop-at-a-time gain and phase margins (re-exported by :mod:`.freq`).
- :mod:`.iso14839`: ISO 14839-3 evaluation zones for the peak sensitivity.
- :mod:`.campbell`: closed-loop eigenvalue sweeps over speed (whirl direction, Campbell and damping maps).
"""
