"""Frequency-domain results of a continuous-time linear system, in one place for the loop's metrics.

The package evaluates frequency responses and sensitivity peaks as modal sums over the symmetry blocks of the
closed loop (:func:`shfes_opt.numerics.modal.modal_form`, :meth:`~shfes_opt.numerics.modal.ModalForm.transfer`,
:func:`~shfes_opt.numerics.modal.diagonal_peaks`) and reads the loop-at-a-time margins from a sampled
sensitivity (:mod:`shfes_opt.numerics.margins`). This module re-exports the result types and the margin
function those give. The dense-eigendecomposition and Schur evaluators that used to live here are now the
tests' independent references (``tests/reference_freq.py``).
"""

from __future__ import annotations

from shfes_opt.numerics.margins import Margins, loop_margins
from shfes_opt.numerics.modal import PeakResult

__all__ = ["Margins", "PeakResult", "loop_margins"]
