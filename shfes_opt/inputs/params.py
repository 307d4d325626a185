"""Reading and validating parameter files (TOML) into typed values with their sources.

Every number in a model file is an entry ``key = { value = ..., source = "..." }`` whose source starts with
one of the provenance kinds below. Bad input (in any input file) raises :class:`InputError`,
whose message is one line naming the file, the key and the value, so that a CLI can print it and exit 2 without a
traceback.
"""

from __future__ import annotations

import hashlib
import math
import os
import stat
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shfes_opt.inputs.ranges import RangeTable

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: The kinds of source a number may have. "assumed" values are the model's assumptions, listed in docs/assumptions.md;
#: "designed" (set by hand, with the reasoning) and "tuned" (by the optimiser) are for controller files.
SOURCE_KINDS = ("paper", "derived", "fitted", "assumed", "designed", "tuned")


FILE_KEY = "(file)"  #: key of errors about the whole file (unreadable, not TOML)


#: Largest parameter file read [bytes]: the model file is about 15 kB; a megabyte is no parameter file
#: (and /dev/zero or a huge file is refused before it is read into memory).
MAX_FILE_BYTES = 1 << 20


def one_line(text: str, limit: int | None = None) -> str:
    """``text`` with control characters (newlines in a key or a file name) escaped, so that a message stays on
    one line; cut to ``limit`` characters when given."""
    out = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))
    return out if limit is None or len(out) <= limit else out[:limit - 3] + "..."


class InputError(ValueError):
    """An invalid input file (a model, controller, specification, scenario or schedule file): the message (one
    line) names the file, the key and the value."""

    def __init__(self, file: str | Path, key: str, value: Any, reason: str) -> None:
        self.file = str(file)
        self.key = key
        self.value = value
        self.reason = reason
        try:
            shown = repr(value)
        except (ValueError, RecursionError):   # an int too long to print, a nesting too deep
            shown = f"<{type(value).__name__}>"
        shown = one_line(shown, 80)
        name, key_s, reason_s = one_line(self.file, 200), one_line(key, 120), one_line(reason, 400)
        super().__init__(f"{name}: {reason_s}" if key == FILE_KEY else f"{name}: {key_s} = {shown}: {reason_s}")


@dataclass(frozen=True)
class Provenance:
    """Where one number of a parameter file came from."""

    key: str
    value: Any
    kind: str
    source: str


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


MISSING = _Missing()


class Section:
    """A table of a parameter file being read; records every key it hands out so that leftovers are refused.

    Parameters
    ----------
    data
        The TOML table.
    path
        Dotted key of the table inside the file ("" for the top level).
    file
        File name used in error messages.
    record
        List that collects the :class:`Provenance` of every number read.
    ranges
        The file kind's :class:`~shfes_opt.inputs.ranges.RangeTable`: every number read is checked against the range of
        its dotted key (after the sign and type checks). None: no range checks.
    """

    def __init__(self, data: dict, path: str, file: str, record: list[Provenance],
                 ranges: RangeTable | None = None) -> None:
        if not isinstance(data, dict):
            raise InputError(file, path or FILE_KEY, data, "expected a table")
        self._data = data
        self._path = path
        self._file = file
        self._record = record
        self._ranges = ranges
        self._used: set[str] = set()

    def _key(self, key: str) -> str:
        return f"{self._path}.{key}" if self._path else key

    def error(self, key: str, value: Any, reason: str) -> InputError:
        return InputError(self._file, self._key(key), value, reason)

    def table_error(self, reason: str) -> InputError:
        """An error about the table as a whole (e.g. fields that are inconsistent with each other)."""
        return InputError(self._file, FILE_KEY, None, f"[{self._path}] {reason}")

    def has(self, key: str) -> bool:
        return key in self._data

    def keys(self) -> list[str]:
        """The table's keys as written."""
        return list(self._data)

    def raw(self, key: str) -> Any:
        """The value under ``key`` as written (no provenance), recorded as read; a missing key is an error."""
        if key not in self._data:
            raise self.error(key, MISSING, "required key is missing")
        self._used.add(key)
        return self._data[key]

    def section(self, key: str) -> "Section":
        raw = self.raw(key)
        if not isinstance(raw, dict) or ("value" in raw and set(raw) <= {"value", "source"}):
            raise self.error(key, raw, "expected a table of entries")
        return Section(raw, self._key(key), self._file, self._record, self._ranges)

    def item(self, data: Any, path: str) -> "Section":
        """A table inside an array of tables (``[[stages.tilt]]``), read with this file's ranges."""
        if not isinstance(data, dict):
            raise InputError(self._file, path, data, "expected a table")
        return Section(data, path, self._file, self._record, self._ranges)

    def string(self, key: str, choices: tuple[str, ...] | None = None) -> str:
        raw = self.raw(key)
        if not isinstance(raw, str):
            raise self.error(key, raw, "expected a string")
        if choices is not None and raw not in choices:
            raise self.error(key, raw, f"must be one of {', '.join(choices)}")
        return raw

    def _entry(self, key: str) -> tuple[Any, str]:
        raw = self.raw(key)
        if not isinstance(raw, dict) or "value" not in raw:
            raise self.error(key, raw, 'expected an entry { value = ..., source = "..." }')
        extra = set(raw) - {"value", "source"}
        if extra:
            raise self.error(key, raw, f"unknown field(s) {', '.join(sorted(extra))} in entry")
        source = raw.get("source")
        if not isinstance(source, str) or not source.strip():
            raise self.error(key, raw.get("value"), "entry needs a non-empty source string")
        kind = source.split(":", 1)[0].strip().lower()
        if kind not in SOURCE_KINDS or ":" not in source:
            raise self.error(key, raw.get("value"),
                             f"source must start with one of {', '.join(k + ':' for k in SOURCE_KINDS)}")
        return raw["value"], source

    def _check_number(self, key: str, value: Any, *, integer: bool, positive: bool, nonnegative: bool,
                      negative: bool, lo: float | None, hi: float | None) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, value, "expected a number")
        if isinstance(value, int) and abs(value) > 2**63:
            raise self.error(key, value, "integer too large (more than 64 bits)")
        v = float(value)
        if not math.isfinite(v):
            raise self.error(key, value, "must be finite (NaN and infinity are refused)")
        if integer and not v.is_integer():
            raise self.error(key, value, "expected a whole number")
        if positive and v <= 0:
            raise self.error(key, value, "must be > 0")
        if nonnegative and v < 0:
            raise self.error(key, value, "must be >= 0")
        if negative and v >= 0:
            raise self.error(key, value, "must be < 0")
        if lo is not None and v < lo:
            raise self.error(key, value, f"must be >= {lo:g}")
        if hi is not None and v > hi:
            raise self.error(key, value, f"must be <= {hi:g}")
        if self._ranges is not None:
            bad = self._ranges.violation(self._key(key), v)
            if bad:
                raise self.error(key, value, bad)
        return int(v) if integer else v

    def number(self, key: str, *, integer: bool = False, positive: bool = False, nonnegative: bool = False,
               negative: bool = False, lo: float | None = None, hi: float | None = None) -> float:
        """Read one number entry and record its provenance."""
        value, source = self._entry(key)
        v = self._check_number(key, value, integer=integer, positive=positive, nonnegative=nonnegative,
                               negative=negative, lo=lo, hi=hi)
        self._record.append(Provenance(self._key(key), v, source.split(":", 1)[0].strip().lower(), source))
        return v

    def bare_number(self, key: str, *, nonnegative: bool = False, hi: float | None = None) -> float:
        """Read a plain number (no source): for settings such as a file's claims, not for physical values."""
        return self._check_number(key, self.raw(key), integer=False, positive=False, nonnegative=nonnegative,
                                  negative=False, lo=None, hi=hi)

    def numbers(self, key: str, *, length: int | None = None, integer: bool = False, positive: bool = False,
                nonnegative: bool = False, lo: float | None = None, hi: float | None = None) -> tuple:
        """Read a list-of-numbers entry and record its provenance."""
        value, source = self._entry(key)
        if not isinstance(value, list):
            raise self.error(key, value, "expected a list of numbers")
        if length is not None and len(value) != length:
            raise self.error(key, value, f"expected {length} numbers, got {len(value)}")
        out = tuple(self._check_number(key, v, integer=integer, positive=positive, nonnegative=nonnegative,
                                       negative=False, lo=lo, hi=hi) for v in value)
        self._record.append(Provenance(self._key(key), list(out), source.split(":", 1)[0].strip().lower(), source))
        return out

    def done(self) -> None:
        """Refuse keys of this table that nobody read."""
        for key in self._data:
            if key not in self._used:
                raise self.error(key, self._data[key], "unknown key")


def read_toml(path: str | Path) -> tuple[dict, str]:
    """Parse a TOML file; return its table and the SHA-256 of its bytes.

    Raises
    ------
    InputError
        When the file cannot be read or is not valid TOML.
    """
    p = Path(path)
    blob = read_input_file(p)
    try:
        data = tomllib.loads(blob.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(p, FILE_KEY, str(p), f"is not valid TOML: {exc}") from None
    except RecursionError:
        raise InputError(p, FILE_KEY, str(p), "is not valid TOML: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise InputError(p, FILE_KEY, str(p), f"is not valid TOML: {exc}") from None
    return data, hashlib.sha256(blob).hexdigest()


def read_input_file(path: str | Path, limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of an input file: a regular file (not a FIFO, a device or a folder) of at most ``limit`` bytes.

    Raises
    ------
    InputError
        When the file is missing, unreadable, not a regular file or too large.
    """
    p = Path(path)
    try:
        st = os.stat(p)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(p, FILE_KEY, str(p), "is not a regular file (a FIFO, device or folder is refused)")
        if st.st_size > limit:
            raise InputError(p, FILE_KEY, str(p), f"is {st.st_size} bytes, more than the {limit} a parameter "
                                                  "file may have")
        with open(p, "rb") as fh:
            blob = fh.read(limit + 1)
    except OSError as exc:
        raise InputError(p, FILE_KEY, str(p), f"cannot be read: {exc.strerror or exc}") from None
    if len(blob) > limit:
        raise InputError(p, FILE_KEY, str(p), f"more than the {limit} bytes a parameter file may have")
    return blob


def open_parameter_file(path: str | Path, meta_table: str, ranges: RangeTable | None = None
                        ) -> tuple[Section, list[Provenance], str, str, str]:
    """Parse a parameter file and read its ``[meta_table]`` name and description; every number read from the
    returned section is checked against ``ranges`` (see :class:`Section`).

    Returns
    -------
    (top-level section, provenance record, SHA-256, name, description)
    """
    data, digest = read_toml(path)
    record: list[Provenance] = []
    top = Section(data, "", str(path), record, ranges)
    meta = top.section(meta_table)
    name, description = meta.string("name"), meta.string("description")
    meta.done()
    return top, record, digest, name, description
