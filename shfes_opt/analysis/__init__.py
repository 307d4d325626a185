"""Plant-agnostic linear analysis on numpy state-space matrices.

- :mod:`.freq`: frequency response, sensitivity peaks, loop-at-a-time margins, harmonic (phasor) response.
- :mod:`.iso14839`: ISO 14839-3 evaluation zones for the peak sensitivity.
- :mod:`.campbell`: closed-loop eigenvalue sweeps over speed (whirl direction, Campbell and damping maps).
"""
