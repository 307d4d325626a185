"""Pole conventions shared by the plant, the closed loop and every analysis: the sort order and the damping ratio.

Pure numpy on eigenvalue arrays, so the lowest layers (:mod:`shfes_opt.system.plant`) can use it without importing
anything above them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def sorted_poles(lam: ArrayLike) -> NDArray[np.complex128]:
    """Eigenvalues ``lam`` [1/s] sorted by real part, then imaginary part."""
    lam = np.asarray(lam)
    return lam[np.lexsort((lam.imag, lam.real))]


def eigenvalues(A: ArrayLike) -> NDArray[np.complex128]:
    """Eigenvalues of the square matrix ``A`` [1/s], in the order of :func:`sorted_poles`."""
    return sorted_poles(np.linalg.eigvals(A))


def damping_ratios(lam: ArrayLike, at_origin: float = 0.0) -> NDArray[np.float64]:
    """Damping ratio ``zeta = -Re(lambda) / |lambda|`` of each eigenvalue [-], any shape.

    Parameters
    ----------
    lam
        Eigenvalues [1/s].
    at_origin
        The value given to an eigenvalue at the origin, where the ratio is undefined [-].
    """
    lam = np.asarray(lam)
    mag = np.abs(lam)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mag > 0, -lam.real / mag, at_origin)
