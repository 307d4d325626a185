"""Closed-loop eigenvalue sweeps over spin speed: whirl direction, Campbell diagram and damping map.

Whirl convention (spin about +z, see :mod:`shfes_opt.components.rotor`): a mode whirls forward when
its orbit turns the same way as the spin, ``theta_x = cos(wt)``, ``theta_y = sin(wt)`` (likewise
``x = cos``, ``y = sin``); i.e. the complex coordinate ``phi = x + j y`` turns as ``exp(+j w t)``.

Derivation. Take a mode ``exp(s t)``, ``s = sigma + j w`` with ``w > 0``, whose eigenvector has
entries X, Y at the two coordinates of an orthogonal pair. The real motion is the mode plus its
conjugate, ``x(t) = Re(X e^{st})``, ``y(t) = Re(Y e^{st})``, so (up to the factor e^{sigma t})

    phi(t) = x + j y = c_f e^{+jwt} + conj(c_b) e^{-jwt},   c_f = (X + jY)/2,   c_b = (X - jY)/2.

``|c_f|`` is the forward circular component and ``|c_b|`` the backward one. A forward circle
(``Y = -jX``) has ``c_b = 0``; a backward circle (``Y = +jX``) has ``c_f = 0``. For an ellipse with
semi-axes a >= b, ``(|c_f| - |c_b|) / (|c_f| + |c_b|) = +-b/a``, the signed axis ratio, whatever
the orientation of the ellipse and the (arbitrary) phase of the eigenvector; that ratio, compared
with ``margin``, decides the label. For an eigenvalue with negative imaginary part the same
physical mode is described by the conjugates, so the labels swap (handled by :func:`classify_whirl`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from shfes_opt.numerics.poles import damping_ratios
from shfes_opt.output.files import write_bytes_atomic
from shfes_opt.units import to_rad_per_s

__all__ = [
    "FORWARD",
    "BACKWARD",
    "PLANAR",
    "NONE",
    "whirl_direction",
    "classify_whirl",
    "CampbellSweep",
    "campbell_sweep",
]

FORWARD = "forward"
BACKWARD = "backward"
PLANAR = "planar"  # elliptic orbit flatter than the margin, or the x/y-degenerate case
NONE = "none"  # no motion in the pairs (axial or internal mode) or a real eigenvalue

_CSV_NAME = "campbell.csv"
_JSON_NAME = "campbell.json"
_NPZ_NAME = "campbell.npz"
_STYLE = {
    FORWARD: {"marker": "^", "color": "C0", "label": "forward whirl"},
    BACKWARD: {"marker": "v", "color": "C3", "label": "backward whirl"},
    PLANAR: {"marker": "o", "color": "0.55", "label": "planar / no whirl"},
}


def whirl_direction(
    eigvec_x: ArrayLike,
    eigvec_y: ArrayLike,
    *,
    margin: float = 0.1,
    atol: float = 0.0,
) -> str:
    """Whirl direction of a mode from its eigenvector entries on orthogonal coordinate pairs.

    The eigenvalue must have a POSITIVE imaginary part (module docstring for the derivation).

    Parameters
    ----------
    eigvec_x, eigvec_y : complex scalar or array_like
        Eigenvector entries X, Y on the first and second coordinate of each pair (theta_x and
        theta_y, or x and y) [coordinate units]. Several pairs are combined by their circular
        energies ``sum |c_f|^2`` and ``sum |c_b|^2``, so give pairs in comparable units.
    margin : float
        Minimum signed axis ratio ``(|c_f| - |c_b|) / (|c_f| + |c_b|)`` for a forward
        (``> margin``) or backward (``< -margin``) label [-], in [0, 1).
    atol : float
        Amplitude ``sqrt(sum |X|^2 + |Y|^2)`` at or below which the mode has no motion in the pairs
        [coordinate units].

    Returns
    -------
    str
        ``"forward"``, ``"backward"``, ``"planar"`` or ``"none"``.
    """
    _check_margin(margin)
    X = np.asarray(eigvec_x, dtype=complex).reshape(-1, 1)
    Y = np.asarray(eigvec_y, dtype=complex).reshape(-1, 1)
    if X.shape != Y.shape:
        raise ValueError(
            f"eigvec_x and eigvec_y must have the same shape, got {np.shape(eigvec_x)} and {np.shape(eigvec_y)}"
        )
    return str(_labels(X, Y, np.array([atol]), margin)[0])


def _check_margin(margin: float) -> None:
    if not 0.0 <= margin < 1.0:
        raise ValueError(f"margin must be in [0, 1), got {margin!r}")


def _labels(X: np.ndarray, Y: np.ndarray, atol: np.ndarray, margin: float) -> NDArray[np.str_]:
    """Labels of the modes in the columns of X, Y (pairs x modes); ``atol`` per mode."""
    amp = np.sqrt(np.sum(np.abs(X) ** 2 + np.abs(Y) ** 2, axis=0))
    cf = np.sqrt(np.sum(np.abs(X + 1j * Y) ** 2, axis=0)) / 2.0
    cb = np.sqrt(np.sum(np.abs(X - 1j * Y) ** 2, axis=0)) / 2.0
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = (cf - cb) / (cf + cb)
    out = np.full(amp.shape, PLANAR, dtype="<U8")
    out[ratio > margin] = FORWARD
    out[ratio < -margin] = BACKWARD
    out[(amp <= atol) | (amp == 0.0)] = NONE
    return out


def classify_whirl(
    eigenvalues: ArrayLike,
    eigenvectors: ArrayLike,
    pairs: Sequence[tuple[int, int]],
    *,
    margin: float = 0.1,
    rtol: float = 1e-6,
) -> NDArray[np.str_]:
    """Whirl label of every eigenvalue of one eigen-decomposition.

    Parameters
    ----------
    eigenvalues : complex array_like, shape (n,)
        Eigenvalues [1/s].
    eigenvectors : complex array_like, shape (m, n)
        Right eigenvectors as columns (``numpy.linalg.eig`` layout).
    pairs : sequence of (int, int)
        State indices (ix, iy) of orthogonal coordinate pairs, e.g. [(i_theta_x, i_theta_y),
        (i_x, i_y)]. Use displacement states (not velocities) in comparable units.
    margin : float
        See :func:`whirl_direction`.
    rtol : float
        A mode whose pair amplitude is at most ``rtol`` times its whole eigenvector's norm is
        ``"none"`` [-]. Scale-dependent: the eigenvector mixes units.

    Returns
    -------
    ndarray of str, shape (n,)
        Real eigenvalues get ``"none"``; negative-imaginary ones get the label of their conjugate.
    """
    _check_margin(margin)
    lam = np.asarray(eigenvalues, dtype=complex).ravel()
    V = np.asarray(eigenvectors, dtype=complex)
    if V.ndim != 2 or V.shape[1] != lam.size:
        raise ValueError(f"eigenvectors must have shape (m, {lam.size}), got {V.shape}")
    idx = np.asarray(pairs, dtype=int).reshape(-1, 2)
    if idx.size == 0 or idx.min() < 0 or idx.max() >= V.shape[0]:
        raise ValueError(f"pairs must be row indices of the eigenvectors (0..{V.shape[0] - 1}), got {pairs!r}")
    Vp = np.where(lam.imag > 0, V, V.conj())  # the +j member of each conjugate pair
    out = _labels(Vp[idx[:, 0]], Vp[idx[:, 1]], rtol * np.linalg.norm(V, axis=0), margin)
    out[lam.imag == 0.0] = NONE
    return out


# --------------------------------------------------------------------------------------------
# Results object
# --------------------------------------------------------------------------------------------
def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x


@dataclass(frozen=True, eq=False)
class CampbellSweep:
    """Closed-loop eigenvalues over a speed sweep.

    Columns are not mode-tracked: eigenvalue j at one speed need not be the same mode as column j
    at the next (plots scatter the points for that reason).

    Parameters
    ----------
    speeds_rpm : ndarray, shape (ns,)
        Spin speeds [rpm].
    eigenvalues : complex ndarray, shape (ns, n)
        Closed-loop eigenvalues at each speed [1/s].
    whirl : ndarray of str, shape (ns, n)
        Whirl label of each eigenvalue (``"forward"``, ``"backward"``, ``"planar"``, ``"none"``).
    metadata : dict
        Free-form, JSON-serialisable description (model, controller, units...).
    """

    speeds_rpm: NDArray[np.float64]
    eigenvalues: NDArray[np.complex128]
    whirl: NDArray[np.str_]
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        speeds = np.asarray(self.speeds_rpm, dtype=float)
        lam = np.asarray(self.eigenvalues, dtype=complex)
        whirl = np.asarray(self.whirl, dtype=str)
        if speeds.ndim != 1:
            raise ValueError(f"speeds_rpm must be 1-D, got shape {speeds.shape}")
        if lam.ndim != 2 or lam.shape[0] != speeds.size:
            raise ValueError(f"eigenvalues must have shape ({speeds.size}, n), got {lam.shape}")
        if whirl.shape != lam.shape:
            raise ValueError(f"whirl must have the shape of eigenvalues {lam.shape}, got {whirl.shape}")
        bad = set(np.unique(whirl)) - {FORWARD, BACKWARD, PLANAR, NONE}
        if bad:
            raise ValueError(f"unknown whirl labels {sorted(bad)}")
        if not (np.all(np.isfinite(speeds)) and np.all(np.isfinite(lam))):
            raise ValueError("speeds_rpm and eigenvalues must be finite")
        object.__setattr__(self, "speeds_rpm", _readonly(speeds))
        object.__setattr__(self, "eigenvalues", _readonly(lam))
        object.__setattr__(self, "whirl", _readonly(whirl.astype("<U8")))
        object.__setattr__(self, "metadata", dict(self.metadata))

    # ----------------------------------------------------------------------------------------
    @property
    def frequencies_hz(self) -> NDArray[np.float64]:
        """Damped natural frequencies |Im(lambda)| / (2 pi) [Hz], shape (ns, n)."""
        return np.abs(self.eigenvalues.imag) / (2.0 * np.pi)

    @property
    def damping_ratios(self) -> NDArray[np.float64]:
        """Damping ratios zeta = -Re(lambda) / |lambda| [-], shape (ns, n); 0 for lambda = 0."""
        return damping_ratios(self.eigenvalues)

    def min_damping(self, f_max_hz: float | None = None) -> NDArray[np.float64]:
        """Smallest damping ratio at each speed [-], shape (ns,), over modes below ``f_max_hz`` [Hz]."""
        zeta = np.where(self._mask(f_max_hz, positive_only=False), self.damping_ratios, np.inf)
        return zeta.min(axis=1)

    def max_real(self) -> NDArray[np.float64]:
        """Largest real part at each speed [1/s], shape (ns,); >= 0 means unstable."""
        return self.eigenvalues.real.max(axis=1)

    def _mask(self, f_max_hz: float | None, *, positive_only: bool) -> NDArray[np.bool_]:
        keep = self.eigenvalues.imag > 0 if positive_only else self.eigenvalues.imag >= 0
        if f_max_hz is not None:
            keep &= self.frequencies_hz <= f_max_hz
        return keep

    # ----------------------------------------------------------------------------------------
    def summary(self, f_max_hz: float | None = None) -> list[dict]:
        """Per-speed summary: min damping (and its frequency), max real part, stability."""
        zeta = np.where(self._mask(f_max_hz, positive_only=False), self.damping_ratios, np.inf)
        jmin = np.argmin(zeta, axis=1)
        rows = []
        for i, speed in enumerate(self.speeds_rpm):
            rows.append(
                {
                    "speed_rpm": float(speed),
                    "min_damping": float(zeta[i, jmin[i]]),
                    "min_damping_f_hz": float(self.frequencies_hz[i, jmin[i]]),
                    "max_real_per_s": float(self.eigenvalues[i].real.max()),
                    "stable": bool(self.eigenvalues[i].real.max() < 0.0),
                }
            )
        return rows

    def files(self, *, f_max_hz: float | None = None) -> dict[str, bytes]:
        """``campbell.csv``, ``campbell.json`` and ``campbell.npz`` as name -> bytes.

        The CSV has one row per speed per eigenvalue with positive imaginary part and frequency at
        most ``f_max_hz`` [Hz] (all if None); columns ``speed_rpm`` [rpm], ``re`` [1/s], ``im``
        [rad/s], ``f_hz`` [Hz], ``zeta`` [-], ``whirl``. The JSON holds the metadata and a summary
        per speed over all eigenvalues (real ones included) below the cap. The NPZ holds the full
        arrays, for :meth:`load`.
        """
        keep = self._mask(f_max_hz, positive_only=True)
        zeta = self.damping_ratios
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["speed_rpm", "re", "im", "f_hz", "zeta", "whirl"])
        for i, speed in enumerate(self.speeds_rpm):
            for j in np.flatnonzero(keep[i]):
                lam = self.eigenvalues[i, j]
                writer.writerow(
                    [
                        repr(float(speed)),
                        repr(float(lam.real)),
                        repr(float(lam.imag)),
                        repr(float(lam.imag / (2.0 * np.pi))),
                        repr(float(zeta[i, j])),
                        str(self.whirl[i, j]),
                    ]
                )
        doc = {
            "kind": "shfes-opt campbell sweep",
            "format_version": 1,
            "columns": {"speed_rpm": "rpm", "re": "1/s", "im": "rad/s", "f_hz": "Hz", "zeta": "-", "whirl": "-"},
            "f_max_hz": f_max_hz,
            "n_speeds": int(self.speeds_rpm.size),
            "n_eigenvalues": int(self.eigenvalues.shape[1]),
            "metadata": self.metadata,
            "summary": self.summary(f_max_hz),
        }
        npz = io.BytesIO()
        np.savez(npz, speeds_rpm=self.speeds_rpm, eigenvalues=self.eigenvalues, whirl=self.whirl)
        return {_CSV_NAME: buf.getvalue().encode(), _NPZ_NAME: npz.getvalue(),
                _JSON_NAME: (json.dumps(_jsonable(doc), indent=2, allow_nan=False) + "\n").encode()}

    def save(self, folder: str | os.PathLike, *, f_max_hz: float | None = None) -> dict[str, Path]:
        """Write :meth:`files` into ``folder``, each file atomically (a reader never sees a partial file).

        Returns
        -------
        dict
            ``{"csv": path, "json": path, "npz": path}``.
        """
        out = Path(folder)
        paths = {}
        for name, blob in self.files(f_max_hz=f_max_hz).items():
            write_bytes_atomic(out / name, blob)
            paths[name.rsplit(".", 1)[1]] = out / name
        return paths

    @classmethod
    def load(cls, folder: str | os.PathLike) -> CampbellSweep:
        """Read a sweep written by :meth:`save` (arrays from the NPZ, metadata from the JSON)."""
        out = Path(folder)
        with np.load(out / _NPZ_NAME, allow_pickle=False) as data:
            speeds, lam, whirl = data["speeds_rpm"], data["eigenvalues"], data["whirl"]
        meta = json.loads((out / _JSON_NAME).read_text()).get("metadata", {})
        return cls(speeds_rpm=speeds, eigenvalues=lam, whirl=whirl, metadata=meta)

    # ----------------------------------------------------------------------------------------
    def plot_campbell(
        self,
        f_max_hz: float | None = None,
        harmonics: Sequence[float] = (1, 2, 3),
        *,
        title: str | None = None,
    ) -> Figure:
        """Campbell diagram: closed-loop natural frequencies [Hz] against speed [rpm].

        Forward and backward whirl are marked with different markers and colours; the lines
        ``n * speed / 60`` [Hz] are drawn for each n in ``harmonics`` (1x is synchronous, higher
        orders the runout harmonics). Only eigenvalues with positive imaginary part are shown.
        Returns the figure without showing it.
        """
        fig = Figure(figsize=(7.0, 4.5), layout="constrained")
        ax = fig.add_subplot()
        keep = self._mask(f_max_hz, positive_only=True)
        speeds = np.broadcast_to(self.speeds_rpm[:, None], self.eigenvalues.shape)
        f = self.frequencies_hz
        for label in (FORWARD, BACKWARD, PLANAR):
            sel = keep & (np.isin(self.whirl, [PLANAR, NONE]) if label == PLANAR else self.whirl == label)
            if np.any(sel):
                style = _STYLE[label]
                ax.scatter(
                    speeds[sel], f[sel], s=12, marker=style["marker"], color=style["color"], label=style["label"]
                )
        top = f_max_hz if f_max_hz is not None else (float(f[keep].max()) * 1.05 if np.any(keep) else 1.0)
        rpm = np.array([min(self.speeds_rpm.min(), 0.0), self.speeds_rpm.max()])
        for k, order in enumerate(harmonics):
            color = f"C{(k + 4) % 10}"
            ax.plot(rpm, order * rpm / 60.0, linestyle="--", linewidth=1.0, color=color, label=f"{order:g}x")
        ax.set_xlim(rpm[0], rpm[1] if rpm[1] > rpm[0] else rpm[0] + 1.0)
        ax.set_ylim(0.0, top)
        _label_speed_axes(ax, "natural frequency [Hz]", title or "Campbell diagram (closed loop)", "upper left")
        return fig

    def plot_damping(
        self,
        f_max_hz: float | None = None,
        zeta_floor: float | None = None,
        *,
        title: str | None = None,
    ) -> Figure:
        """Damping map: damping ratio [-] against speed [rpm], coloured by frequency [Hz].

        Eigenvalues with non-negative imaginary part (real poles included: an unstable real pole
        shows at zeta = -1) below ``f_max_hz``; markers follow the whirl direction. ``zeta_floor``
        draws the specified floor. Returns the figure without showing it.
        """
        fig = Figure(figsize=(7.0, 4.5), layout="constrained")
        ax = fig.add_subplot()
        keep = self._mask(f_max_hz, positive_only=False)
        speeds = np.broadcast_to(self.speeds_rpm[:, None], self.eigenvalues.shape)
        f, zeta = self.frequencies_hz, self.damping_ratios
        vmax = float(f[keep].max()) if np.any(keep) else 1.0
        mappable = None
        for label in (FORWARD, BACKWARD, PLANAR):
            sel = keep & (np.isin(self.whirl, [PLANAR, NONE]) if label == PLANAR else self.whirl == label)
            if np.any(sel):
                style = _STYLE[label]
                mappable = ax.scatter(
                    speeds[sel], zeta[sel], c=f[sel], s=14, marker=style["marker"], cmap="viridis",
                    vmin=0.0, vmax=vmax, label=style["label"],
                )
        if mappable is not None:
            fig.colorbar(mappable, ax=ax, label="frequency [Hz]")
        if zeta_floor is not None:
            ax.axhline(zeta_floor, color="C3", linestyle="--", linewidth=1.2, label=f"floor zeta = {zeta_floor:g}")
        _label_speed_axes(ax, "damping ratio [-]", title or "Closed-loop damping map", "best")
        return fig


def _label_speed_axes(ax, ylabel: str, title: str, legend_loc: str) -> None:
    """Labels, grid and legend of a plot against speed [rpm] (the Campbell diagram and the damping map)."""
    ax.set_xlabel("speed [rpm]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc=legend_loc, fontsize="small")


def campbell_sweep(
    speeds_rpm: ArrayLike,
    system_matrix: Callable[[float], ArrayLike] | Sequence[ArrayLike],
    pairs: Sequence[tuple[int, int]],
    *,
    margin: float = 0.1,
    metadata: Mapping[str, Any] | None = None,
) -> CampbellSweep:
    """Dense eigenvalue sweep of a speed-dependent closed loop.

    Parameters
    ----------
    speeds_rpm : array_like, shape (ns,)
        Speeds [rpm].
    system_matrix : callable or sequence of arrays
        ``system_matrix(omega)`` -> closed-loop A (n, n) at spin speed ``omega`` [rad/s] (SI:
        the rpm-to-rad/s conversion is done here); or the matrices themselves, one per speed, in order.
    pairs : sequence of (int, int)
        State indices of orthogonal coordinate pairs for :func:`classify_whirl`.
    margin : float
        See :func:`whirl_direction`.
    metadata : mapping, optional
        Stored in the result.

    Returns
    -------
    CampbellSweep
        Eigenvalues at each speed sorted by imaginary part, then real part.
    """
    speeds = np.asarray(speeds_rpm, dtype=float).ravel()
    if callable(system_matrix):
        matrices = (system_matrix(to_rad_per_s(rpm)) for rpm in speeds)
    else:
        matrices = list(system_matrix)
        if len(matrices) != speeds.size:
            raise ValueError(f"{len(matrices)} system matrices for {speeds.size} speeds")
    lams, labels = [], []
    for A in matrices:
        A = np.asarray(A, dtype=float)
        lam, V = np.linalg.eig(A)
        order = np.lexsort((lam.real, lam.imag))
        lams.append(lam[order])
        labels.append(classify_whirl(lam[order], V[:, order], pairs, margin=margin))
    n = {a.size for a in lams}
    if len(n) > 1:
        raise ValueError(f"system_matrix returned different sizes over the sweep: {sorted(n)}")
    return CampbellSweep(
        speeds_rpm=speeds,
        eigenvalues=np.array(lams).reshape(speeds.size, -1),
        whirl=np.array(labels).reshape(speeds.size, -1),
        metadata=dict(metadata or {}),
    )
