"""Command-line entry points (``main(argv=None) -> int``) and their shared edge handling.

Every command ends in one of: exit 0 with finite output; 1 (the command's own verdict, e.g. a check that fails);
2, bad input (a parameter file, a command-line value, an unusable ``--out``), one line on stderr; 3, the model
could not be evaluated (a numerical failure at some stage), one line on stderr naming the stage. No input gives
a traceback: :func:`run` catches every failure at the edge (``SHFES_TRACEBACK=1`` re-raises it, for debugging).
NaN or infinity in any output is an evaluation failure, never printed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import warnings
from contextlib import contextmanager
from typing import Any, Callable, Iterator

import numpy as np

from shfes_opt.inputs.params import FILE_KEY, InputError, one_line, read_input_file
from shfes_opt.output.files import NonFiniteOutput, OutFolderError, first_nonfinite
from shfes_opt.system.plant import build_plant
from shfes_opt.workflows.common import claimed_model_file, speed_within

EXIT_BAD_INPUT = 2
EXIT_EVALUATION = 3

#: Most speeds in one sweep or check grid: 0 to 1.2 x 5000 rpm every 3 rpm; at about 0.1-0.2 s a speed (one
#: linearisation, the symmetry blocks' eigenvalues and the exact-eddy count) some minutes of work.
MAX_GRID_POINTS = 2001


class UsageError(Exception):
    """A bad command-line value: printed on one line, exit status 2."""


class EvaluationError(Exception):
    """A numerical failure while evaluating the model, at a named stage: exit status 3."""

    def __init__(self, stage: str, exc: BaseException) -> None:
        self.stage = stage
        self.exc = exc
        detail = one_line(str(exc), 300) or "(no message)"
        super().__init__(f"the model could not be evaluated (stage: {stage}): {type(exc).__name__}: {detail}")


class Parser(argparse.ArgumentParser):
    """``argparse`` with its errors on one line (no usage block) and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: {one_line(message, 300)} (see {self.prog} --help)\n")


@contextmanager
def stage(name: str) -> Iterator[None]:
    """Label the work in the block: a numerical failure in it becomes an :class:`EvaluationError` (exit 3)
    naming ``name``; bad input (InputError, UsageError, OutFolderError) passes through as it is."""
    try:
        yield
    except (InputError, UsageError, OutFolderError, EvaluationError):
        raise
    except NonFiniteOutput as exc:
        raise EvaluationError(name, exc) from exc
    except Exception as exc:  # noqa: BLE001 - every numerical failure of the model: LinAlgError, casadi's, ...
        raise EvaluationError(name, exc) from exc


def run(prog: str, body: Callable[[], int]) -> int:
    """Run a command's body and map every failure to one line on stderr and its exit status."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            status = body()
        except SystemExit:
            raise
        except KeyboardInterrupt:
            raise
        except BrokenPipeError:        # the reader went away (| head): nothing more to say
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            return 0
        except (InputError, UsageError, OutFolderError) as exc:
            return _fail(prog, exc, EXIT_BAD_INPUT)
        except EvaluationError as exc:
            return _fail(prog, exc, EXIT_EVALUATION)
        except Exception as exc:  # noqa: BLE001 - no traceback for any input
            return _fail(prog, EvaluationError("unlabelled", exc), EXIT_EVALUATION)
    for w in caught:           # a run that succeeded shows its warnings as it would have
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    return status


def _fail(prog: str, exc: BaseException, status: int) -> int:
    if os.environ.get("SHFES_TRACEBACK"):
        raise exc
    print(f"{prog}: {one_line(str(exc), 1000)}", file=sys.stderr)
    return status


# ---- outputs ----------------------------------------------------------------------------------------------------
#: "nan", "inf", "-inf", "infinity" as a word of a report (not inside a name or a path such as /tmp/inf/x.toml)
_NONFINITE_TEXT = re.compile(r"(?<![\w/.\\-])[-+]?(?:nan|inf(?:inity)?)(?![\w/.\\-])", re.IGNORECASE)


def emit_json(obj: Any, what: str) -> None:
    """Print ``obj`` as JSON unless it holds NaN or infinity (then exit 3, nothing printed)."""
    hit = first_nonfinite(obj)
    if hit is not None:
        raise EvaluationError(what, NonFiniteOutput(f"non-finite value at {hit}"))
    print(json.dumps(obj, indent=1, allow_nan=False))


def emit_text(text: str, what: str, head: str = "", tail: str = "") -> None:
    """Print ``head + text + tail`` unless a number in ``text`` is NaN or infinity (then exit 3, nothing printed);
    ``head`` and ``tail`` are not searched: they hold names and paths, not results."""
    m = _NONFINITE_TEXT.search(text)
    if m is not None:
        line = text[:m.start()].count("\n") + 1
        raise EvaluationError(what, NonFiniteOutput(f"non-finite value {m.group(0)!r} in line {line} of the report"))
    print(head + text + tail)


# ---- bounds on command-line values -------------------------------------------------------------------------------
def check_speed(flag: str, rpm: float, rated: float, *, positive: bool = False) -> float:
    """A speed [rpm] from the command line: finite, >= 0 (> 0 with ``positive``) and at most MAX_OVERSPEED times
    the model's rated speed ``rated`` [rpm]."""
    try:
        speed_within(flag, rpm, rated, positive=positive)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return rpm


def check_grid(what: str, lo: float, hi: float, step: float) -> None:
    """A speed grid from ``lo`` to ``hi`` every ``step`` [rpm] has at most MAX_GRID_POINTS points."""
    if not (math.isfinite(step) and step > 0):
        raise UsageError(f"{what}: step {step!r} must be a finite number > 0 [rpm]")
    n = (hi - lo) / step + 1
    if n > MAX_GRID_POINTS:
        raise UsageError(f"{what}: {lo:g}..{hi:g} rpm every {step:g} rpm is {math.ceil(n)} speeds, more than "
                         f"{MAX_GRID_POINTS}; take a larger step")


def check_input_file(path: str) -> None:
    """Refuse an input path that is not a regular file of at most a megabyte before anything opens it (a FIFO
    would block, /dev/zero eat memory): InputError naming the file."""
    read_input_file(path)


def model_file(explicit: str | None, claims: dict, owner: str) -> str:
    """The plant a command runs a controller on: ``--model`` when given, else the model the claims of the
    controller or schedule file ``owner`` name (InputError naming ``owner`` and ``claims.model`` when there is no
    such file), else the default model (:func:`shfes_opt.workflows.common.claimed_model_file`)."""
    return str(claimed_model_file(explicit, claims, owner))


def build_plant_checked(model):
    """``build_plant`` at the edge: a ValueError of the model's own checks (e.g. no eddy-fit order meets the
    file's error bounds) is bad input (exit 2, naming the file); any numerical failure is exit 3."""
    with stage("building the plant"):
        try:
            return build_plant(model)
        except np.linalg.LinAlgError:
            raise
        except ValueError as exc:
            raise InputError(model.path, FILE_KEY, None, str(exc)) from None
