"""Pole conventions shared by the plant, the closed loop and every analysis: the sort order, the damping ratio and
the damping above which a pole is no vibration.

Pure numpy on eigenvalue arrays, so the lowest layers (:mod:`shfes_opt.system.plant`) can use it without importing
anything above them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Damping ratio [-] at and above which a pole is not a vibration mode. The fitted eddy-current model
#: (:mod:`shfes_opt.components.eddy`) stands in for the fractional response's branch cut on the negative real
#: axis with real poles (damping 1), which the loop's coupling splits into nearly real pairs (0.92 to 1 in the
#: committed loops); no damping floor applies to them, and the exact-eddy verification has no counterpart for
#: them. Everything that does vibrate lies below: the Pade dead time's pair at sqrt(3)/2 = 0.866 (fixed by its
#: form, :class:`shfes_opt.control.blocks.Digital`), a Butterworth filter's 0.707, the rotor and housing modes.
BRANCH_CUT_DAMPING = 0.9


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


def oscillatory(lam: ArrayLike) -> NDArray[np.bool_]:
    """Whether each eigenvalue ``lam`` [1/s] is a vibration mode: damping ratio below :data:`BRANCH_CUT_DAMPING`
    (a pole at the origin counts, with damping 0; unstable real poles, damping -1, count too)."""
    return damping_ratios(lam) < BRANCH_CUT_DAMPING
