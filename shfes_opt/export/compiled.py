"""The exported controller compiled by the machine's C compiler and called from Python (``ctypes``): what the
closed-loop checks run in place of the simulator's own discrete controller (issue 19, item 2).

:func:`compile_c` is the one place the C compiler is invoked (``cc``, or ``$CC``), with the warnings the export
promises to be clean under (``-std=c99 -Wall -Wextra -Werror``). :class:`CompiledController` loads one precision
of an exported folder's controller as a shared library: its state is the header's struct (``xc`` and
``u_target``, every field of the precision's real type), which it exposes as arrays, so a run can start the C
controller from the simulator's bumpless initial state and move its set point sample by sample.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from shfes_opt.export.controller_c import FILES, PRECISIONS

#: The flags every exported file compiles cleanly under (the issue's promise, and ``-Werror`` to keep it).
WARNINGS = ("-std=c99", "-Wall", "-Wextra", "-Werror")


class CompileError(RuntimeError):
    """The C compiler is missing or refused a file (its diagnostics in the message)."""


def compiler() -> str | None:
    """The C compiler: ``$CC`` if set, else ``cc`` on PATH (None: none found)."""
    return shutil.which(os.environ.get("CC", "cc"))


def compile_c(sources: list[Path], output: Path, *, shared: bool = True, optimise: str = "-O2",
              extra: tuple[str, ...] = ()) -> Path:
    """Compile ``sources`` into ``output`` (a shared library, or with ``shared=False`` a program), linking libm."""
    cc = compiler()
    if cc is None:
        raise CompileError("no C compiler: set $CC or put `cc` on PATH")
    cmd = [cc, *WARNINGS, optimise, *(("-shared", "-fPIC") if shared else ()), *extra,
           *(str(s) for s in sources), "-o", str(output), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise CompileError(f"{' '.join(cmd)} failed:\n{res.stderr}")
    return Path(output)


class CompiledController:
    """One precision of an exported controller (``folder`` as ``shfes-export`` writes it), compiled and loaded.

    ``n_state`` is the controller's state size (``SHFES_N_STATE``: :attr:`DiscreteController.layout.n`).
    """

    def __init__(self, folder: Path, n_state: int, precision: str = "double", build: Path | None = None):
        prec = PRECISIONS[precision]
        self.precision = precision
        self.real = ctypes.c_double if precision == "double" else ctypes.c_float
        self.dtype = np.float64 if precision == "double" else np.float32
        folder = Path(folder)
        build = Path(build) if build is not None else folder
        self.library = compile_c([folder / FILES[precision][1]], build / f"lib{prec.prefix}_controller.so")
        self._lib = ctypes.CDLL(str(self.library))

        class State(ctypes.Structure):
            _fields_ = [("xc", self.real * n_state), ("u_target", self.real * 5)]

        self.state = State()
        arr = ctypes.POINTER(self.real)
        self._init = getattr(self._lib, f"{prec.prefix}_init")
        self._init.argtypes, self._init.restype = [ctypes.c_void_p], None
        self._step = getattr(self._lib, f"{prec.prefix}_step")
        self._step.argtypes, self._step.restype = [ctypes.c_void_p, arr, self.real, arr], None
        self._u = (self.real * 5)()
        self._out = (self.real * 5)()
        self.xc = np.ctypeslib.as_array(self.state.xc)            # views of the struct's fields
        self.u_target = np.ctypeslib.as_array(self.state.u_target)
        self._init(ctypes.byref(self.state))

    def reset(self, xc: np.ndarray | None = None, u_target: np.ndarray | None = None) -> None:
        """``shfes_init``, then the state and set point given (rounded to the precision)."""
        self._init(ctypes.byref(self.state))
        if xc is not None:
            self.xc[:] = np.asarray(xc, float)
        if u_target is not None:
            self.u_target[:] = np.asarray(u_target, float)

    def step(self, u_volts: np.ndarray, omega_rad_per_s: float) -> np.ndarray:
        """One sample: the five sensor voltages and the measured speed in, the five DAC commands out."""
        np.ctypeslib.as_array(self._u)[:] = u_volts
        self._step(ctypes.byref(self.state), self._u, self.real(omega_rad_per_s), self._out)
        return np.ctypeslib.as_array(self._out).astype(float)


__all__ = ["WARNINGS", "CompileError", "CompiledController", "compile_c", "compiler"]
