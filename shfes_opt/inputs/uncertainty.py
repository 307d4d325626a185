"""The plant's uncertainty as data: ``tuning/uncertainty.toml`` into an :class:`Uncertainty` box over model keys.

An uncertainty file names the keys of one model file that vary, each as a table named by the model file's dotted
key::

    [uncertainty]
    name = "..."
    description = "..."

    [base]
    model = "models/shfes-100kwh.toml"      # the model it varies, a name relative to the data root

    [parameters."bearing.kp_tilt_n_m_per_rad"]
    kind = "factor"                         # factor: value x f; offset: value + d
    lo = { value = 0.9, source = "assumed: ..." }
    hi = { value = 1.1, source = "assumed: ..." }
    distribution = "uniform"                # or "normal": the range as +-3 sigma about its middle, truncated
    scales = false                          # optional (default true): a box scale leaves this range as it is

(``model`` sits in ``[base]`` because the file's ``[uncertainty]`` table holds the name and description only,
as every parameter file's meta table.)

A *point* ``x`` of the box is a vector of the factors and offsets themselves, one per parameter in the file's
order: the nominal point is 1 for a factor and 0 for an offset. A point becomes a model file's text
(:meth:`Uncertainty.model_text`: those keys' values and sources rewritten, every other byte kept) and a
:class:`~shfes_opt.inputs.model.ModelParams` through the normal loader (:meth:`Uncertainty.apply`), so every
physical check of a model applies to a draw: one that breaks the inertia triangle Ip <= 2 It is refused with the
loader's line and the draw's values (:class:`DrawError`).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import re
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.random import PCG64, Generator
from scipy.special import ndtr, ndtri

from shfes_opt.components.sensor import CALIBRATED_KEYS, OPTIONAL_KEYS
from shfes_opt.inputs.data import named_file, record_name
from shfes_opt.inputs.model import ModelParams, load_model
from shfes_opt.inputs.params import (
    InputError,
    Provenance,
    Section,
    one_line,
    open_parameter_file,
    read_input_file,
)
from shfes_opt.inputs.ranges import MODEL_RANGES, UNCERTAINTY_RANGES

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

KINDS = ("factor", "offset")
DISTRIBUTIONS = ("uniform", "normal")
#: A "normal" parameter's range is this many standard deviations either side of its middle (and truncated to it).
NORMAL_SIGMAS = 3.0
#: Most parameters :meth:`Uncertainty.corners` enumerates at once: 2^16 = 65536 corners (a check each is hours).
MAX_CORNER_PARAMETERS = 16
#: How many files deep ``[base] extends`` may go.
MAX_EXTENDS = 4


@dataclass(frozen=True)
class UncertainParameter:
    """One varied key of a model file.

    Parameters
    ----------
    key
        The model file's dotted key, e.g. ``bearing.kp_tilt_n_m_per_rad``.
    kind
        "factor" (the key's value times x) or "offset" (the key's value plus x, in the key's unit).
    lo, hi
        The range of x [-, or the key's unit for an offset]; it contains the nominal point (1, or 0), lo < hi.
    distribution
        "uniform" over [lo, hi], or "normal" with mean (lo + hi)/2 and standard deviation (hi - lo)/6, truncated
        to [lo, hi].
    source
        Where the range came from: the sources of lo and hi.
    scales
        Whether :meth:`Uncertainty.scaled` narrows the range (the file's ``scales = false``: a range that is a
        requirement, such as the digital loop's delay, not a spread about a nominal point to narrow).
    """

    key: str
    kind: str
    lo: float
    hi: float
    distribution: str
    source: str
    scales: bool = True

    @property
    def nominal(self) -> float:
        """The point that leaves the model as it is: 1 for a factor, 0 for an offset."""
        return 1.0 if self.kind == "factor" else 0.0

    def value_at(self, base: float, x: float) -> float:
        """The key's value at ``x`` when the model file's value is ``base``."""
        return float(base) * float(x) if self.kind == "factor" else float(base) + float(x)

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Map uniform numbers u in [0, 1) to draws of x (inverse CDF, so one u gives one draw)."""
        if self.distribution == "uniform":
            x = self.lo + u * (self.hi - self.lo)
        else:
            edge = ndtr(-NORMAL_SIGMAS)
            z = ndtri(edge + u * (1.0 - 2.0 * edge))
            x = 0.5 * (self.lo + self.hi) + z * (self.hi - self.lo) / (2.0 * NORMAL_SIGMAS)
        return np.clip(x, self.lo, self.hi)


class DrawError(InputError):
    """A point of the box whose model the model loader refuses: the loader's one line, then the point's values."""

    def __init__(self, cause: InputError, file: str, drawn: str) -> None:
        super().__init__(file, cause.key, cause.value, cause.reason)
        self.args = (f"{self.args[0]}; the draw: {drawn}",)


@dataclass(frozen=True)
class Uncertainty:
    """A box of model-key variations (an uncertainty file, validated).

    Points ``x`` are arrays of shape (p,) of the factors and offsets themselves, one per entry of
    ``parameters`` in the file's order (``keys``); point sets have shape (n, p).
    """

    name: str
    description: str
    path: str
    sha256: str
    model: str                                   #: the model file it varies, as named in the file
    parameters: tuple[UncertainParameter, ...]
    provenance: tuple[Provenance, ...] = ()      #: every number read, with its source (``parameters.<key>.lo``)
    scale: float = 1.0                           #: the file's box scaled by this about nominal (:meth:`scaled`)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(q.key for q in self.parameters)

    @property
    def lo(self) -> np.ndarray:
        return np.array([q.lo for q in self.parameters])

    @property
    def hi(self) -> np.ndarray:
        return np.array([q.hi for q in self.parameters])

    def nominal(self) -> np.ndarray:
        """The point that leaves the model as it is (factors 1, offsets 0), shape (p,)."""
        return np.array([q.nominal for q in self.parameters])

    def model_path(self) -> Path:
        """The model file this box varies."""
        return named_file(self.model)

    def scaled(self, scale: float) -> Uncertainty:
        """The box shrunk (or kept, ``scale`` 1) about its nominal point: each range ``nominal + scale (lo -
        nominal)`` to ``nominal + scale (hi - nominal)``, same kinds and distributions; named ``<name> x<scale>``
        so that draws and reports say which box they came from (the file on disk is the whole box); ``scale``
        records the product of the scalings from the file's box. A parameter whose file says ``scales = false``
        keeps its range."""
        if not 0.0 < float(scale) <= 1.0:
            raise ValueError(f"scaled: scale = {scale!r}: must be in (0, 1]")
        s = float(scale)
        params = tuple(dataclasses.replace(q, lo=q.nominal + s * (q.lo - q.nominal),
                                           hi=q.nominal + s * (q.hi - q.nominal),
                                           source=f"{q.source} (the box scaled by {s:g} about nominal)")
                       if q.scales else q for q in self.parameters)
        if s == 1.0:
            return self
        base = self.name.removesuffix(f" x{self.scale:g}")
        return dataclasses.replace(self, name=f"{base} x{s * self.scale:g}", parameters=params,
                                   scale=s * self.scale)

    def corners(self, keys: tuple[str, ...] | list[str] | None = None) -> np.ndarray:
        """The vertices of the box, as factors and offsets, shape (2^q, p).

        Parameters
        ----------
        keys
            The parameters whose ends are combined (q of them, at most ``MAX_CORNER_PARAMETERS``); the others stay
            nominal. None: all of them.

        Returns
        -------
        Row i has parameter j of ``keys`` at its ``hi`` when bit q-1-j of i is set, else at its ``lo`` (the first
        key changes slowest: row 0 is all lo, row 2^q - 1 all hi).
        """
        chosen = self.keys if keys is None else tuple(keys)
        unknown = [k for k in chosen if k not in self.keys]
        if unknown or len(set(chosen)) != len(chosen):
            raise ValueError(f"corners: keys {unknown or list(chosen)} are not distinct parameters of {self.path}")
        if len(chosen) > MAX_CORNER_PARAMETERS:
            raise ValueError(f"corners: {len(chosen)} parameters give 2^{len(chosen)} corners; pass at most "
                             f"{MAX_CORNER_PARAMETERS} keys (the others stay nominal)")
        index = [self.keys.index(k) for k in chosen]
        out = np.tile(self.nominal(), (2 ** len(chosen), 1))
        ends = [(self.parameters[j].lo, self.parameters[j].hi) for j in index]
        if index:
            out[:, index] = np.array(list(itertools.product(*ends)))
        return out

    def sample(self, n: int, seed: int) -> np.ndarray:
        """``n`` random points of the box, shape (n, p), from ``Generator(PCG64(seed))``.

        One uniform number per parameter and draw, drawn row by row, through each parameter's inverse CDF: the
        same seed gives the same draws on any machine and any number of workers, and the first k rows of
        ``sample(n, seed)`` are ``sample(k, seed)``. Adding, removing or reordering parameters changes the draws.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"sample: n = {n!r}: must be a whole number >= 0")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"sample: seed = {seed!r}: must be a whole number >= 0")
        u = Generator(PCG64(int(seed))).random((int(n), len(self.parameters)))
        return np.column_stack([q.from_unit(u[:, j]) for j, q in enumerate(self.parameters)])

    def _point(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (len(self.parameters),):
            raise ValueError(f"{self.path}: a point needs {len(self.parameters)} values (one per parameter), "
                             f"got shape {x.shape}")
        for q, v in zip(self.parameters, x):
            if not q.lo <= v <= q.hi:
                raise ValueError(f"{self.path}: {q.key} {q.kind} {v!r} lies outside its range [{q.lo!r}, {q.hi!r}]")
        return x

    def values(self, model: ModelParams, x) -> dict[str, float]:
        """The values of the varied keys at point ``x``, in the model file's units, from the file values that
        ``model`` was loaded with (its provenance)."""
        x = self._point(x)
        base = file_numbers(model)
        missing = [q.key for q in self.parameters if q.key not in base]
        if missing:
            raise ValueError(f"{self.path}: model {model.path} has no key(s) {', '.join(missing)}")
        return {q.key: q.value_at(base[q.key], v) for q, v in zip(self.parameters, x)}

    def model_text(self, base_text: str, x, label: str) -> str:
        """The model file's text at point ``x``: each varied key's value replaced and its source rewritten as
        ``assumed: drawn from <this file> (<label>): <kind> <x> of the file's <value> (<old source>)``; every other
        byte as in ``base_text``.

        Raises
        ------
        ValueError
            When a key is not one ``key = { value = ..., source = "..." }`` line of ``base_text``.
        """
        x = self._point(x)
        label = one_line(label)
        lines = base_text.splitlines(keepends=True)
        spans = _entry_lines(lines)
        original = tomllib.loads(base_text)
        expected = copy.deepcopy(original)
        for q, v in zip(self.parameters, x):
            if q.key not in spans and q.key in OPTIONAL_KEYS and not _has(original, q.key):
                lines, spans = _insert_optional(lines, q.key, original)
                _lookup(expected, q.key.rsplit(".", 1)[0])[q.key.rsplit(".", 1)[1]] = dict(
                    _lookup(original, q.key))
            if q.key not in spans:
                raise ValueError(f"{self.path}: {q.key} is not a one-line {{ value, source }} entry of the model text")
            i, m = spans[q.key]
            entry = _lookup(original, q.key)
            new_value = q.value_at(entry["value"], v)
            source = (f"assumed: drawn from {record_name(self.path)} ({label}): {q.kind} {float(v)!r} of the file's "
                      f"{entry['value']!r} ({entry['source']})")
            lines[i] = (lines[i][:m.start("value")] + repr(new_value) + lines[i][m.end("value"):m.start("source")]
                        + json.dumps(source, ensure_ascii=False) + lines[i][m.end("source"):])
            _lookup(expected, q.key).update(value=new_value, source=source)
        text = "".join(lines)
        if tomllib.loads(text) != expected:                 # the line edit touched nothing else
            raise ValueError(f"{self.path}: editing the model text by line changed more than the varied keys")
        return text

    def describe(self, x) -> str:
        """One line of the point's factors and offsets, by key."""
        x = self._point(x)
        return ", ".join(f"{q.key} {q.kind} {float(v)!r}" for q, v in zip(self.parameters, x))

    def apply(self, model_path: str | Path, x, label: str) -> ModelParams:
        """The model at point ``x``, loaded from :meth:`model_text` through :func:`load_model` with all its checks;
        writes nothing (a temporary folder only).

        The result's ``path`` is ``<model_path>#<label>`` (a model file and a draw, not a file) and its ``sha256``
        that of the drawn text, which :meth:`model_text` gives back.

        Raises
        ------
        DrawError
            (an :class:`InputError`) when the loader refuses the drawn model: its line, then the draw's values.
        """
        point = self._point(x)
        base_text = read_input_file(model_path).decode("utf-8")
        text = self.model_text(base_text, point, label)
        with tempfile.TemporaryDirectory(prefix="shfes-draw-") as folder:
            drawn = Path(folder) / Path(model_path).name
            drawn.write_text(text, encoding="utf-8")
            try:
                model = load_model(drawn)
            except InputError as exc:
                raise DrawError(exc, f"{model_path} drawn from {self.path} ({one_line(label)})",
                                self.describe(point)) from None
        return dataclasses.replace(model, path=f"{model_path}#{one_line(label)}")


#: A table header ``[a.b]`` (not an array of tables) and a one-line entry ``key = { value = ..., source = "..." }``.
_HEADER = re.compile(r"^\s*\[(?!\[)")
_ENTRY = re.compile(r'^\s*(?P<name>[A-Za-z0-9_-]+)\s*=\s*\{\s*value\s*=\s*(?P<value>[^,{}\s]+)\s*,\s*source\s*=\s*'
                    r'(?P<source>"(?:[^"\\\n]|\\.)*")\s*\}\s*(?:#.*)?$')


def _entry_lines(lines: list[str]) -> dict[str, tuple[int, re.Match]]:
    """Dotted key -> (line index, match) of every one-line entry of a model text."""
    table: tuple[str, ...] | None = ()
    out: dict[str, tuple[int, re.Match]] = {}
    for i, line in enumerate(lines):
        if line.lstrip().startswith("[["):
            table = None                                    # an array of tables: nothing in it is varied
        elif _HEADER.match(line):
            table = _header_path(line)
        elif table is not None:
            m = _ENTRY.match(line.rstrip("\r\n"))
            if m:
                key = ".".join((*table, m["name"]))
                out[key] = (-1, m) if key in out else (i, m)
    return {k: v for k, v in out.items() if v[0] >= 0}


def _header_path(line: str) -> tuple[str, ...]:
    """The key segments of a table header line, as TOML reads them (quoted segments included)."""
    node = tomllib.loads(line)
    path = []
    while isinstance(node, dict) and len(node) == 1:
        (k, node), = node.items()
        path.append(k)
    return tuple(path)


def _has(data: dict, key: str) -> bool:
    node = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def _insert_optional(lines: list[str], key: str, original: dict) -> tuple[list[str], dict]:
    """Write an optional key the model text leaves out as the first line of its table, at the value its absence
    means (``original``, the parsed text, gains the entry too). Returns the lines and their entries again."""
    table, name = tuple(key.split(".")[:-1]), key.split(".")[-1]
    at = next((i for i, line in enumerate(lines) if _HEADER.match(line) and not line.lstrip().startswith("[[")
               and _header_path(line) == table), None)
    if at is None:
        raise ValueError(f"{key}: the model text has no [{'.'.join(table)}] table to write it in")
    value, source = OPTIONAL_KEYS[key]
    lines = lines[:at + 1] + [f"{name} = {{ value = {value!r}, source = {json.dumps(source)} }}\n"] + lines[at + 1:]
    _lookup(original, ".".join(table))[name] = {"value": value, "source": source}
    return lines, _entry_lines(lines)


def _lookup(data: dict, key: str) -> dict:
    node = data
    for part in key.split("."):
        node = node[part]
    return node


def file_numbers(model: ModelParams) -> dict[str, float]:
    """The model file's scalar numbers by dotted key (as written in the file, e.g. rpm), whole numbers excluded,
    and the optional keys the file leaves out (:data:`~shfes_opt.components.sensor.OPTIONAL_KEYS`) at the value
    their absence means."""
    given = {p.key: p.value for p in model.provenance if isinstance(p.value, float)}
    return {**{k: float(v) for k, (v, _) in OPTIONAL_KEYS.items()}, **given}


def _read_parameter(params: Section, key: str, base: dict[str, float], model_name: str,
                    record: list) -> UncertainParameter:
    if key not in base:
        raise params.error(key, key, f"is not a numeric key of {model_name} (the dotted key of a "
                                     "{ value, source } entry with a non-integer value, quoted: "
                                     '[parameters."bearing.kp_tilt_n_m_per_rad"])')
    if key in CALIBRATED_KEYS:
        raise params.error(key, key, CALIBRATED_KEYS[key])
    sec = params.section(key)
    kind = sec.string("kind", KINDS)
    lo = sec.number("lo")
    lo_source = record[-1].source
    hi = sec.number("hi")
    hi_source = record[-1].source
    distribution = sec.string("distribution", DISTRIBUTIONS)
    scales = sec.raw("scales") if sec.has("scales") else True
    if not isinstance(scales, bool):
        raise sec.error("scales", scales, "must be true or false (whether a box scale narrows the range)")
    sec.done()
    if hi <= lo:
        raise sec.error("hi", hi, f"must exceed lo = {lo!r} (an empty range varies nothing: leave the key out)")
    nominal = 1.0 if kind == "factor" else 0.0
    if not lo <= nominal <= hi:
        raise sec.error("lo" if lo > nominal else "hi", lo if lo > nominal else hi,
                        f"a {kind} range [{lo!r}, {hi!r}] must contain {nominal:g} (the model as it is)")
    if kind == "factor" and lo < 0:
        raise sec.error("lo", lo, "a factor must be >= 0 (a negative one flips the sign of the value)")
    if kind == "factor" and base[key] == 0.0:
        raise sec.error("kind", kind, f"{key} is 0 in {model_name}: a factor varies nothing, use an offset")
    for end, x in (("lo", lo), ("hi", hi)):
        value = base[key] * x if kind == "factor" else base[key] + x
        bad = MODEL_RANGES.violation(key, value)
        if bad:
            raise sec.error(end, x, f"gives {key} = {value:g} ({kind} of {base[key]:g}), {bad}")
    return UncertainParameter(key=key, kind=kind, lo=lo, hi=hi, distribution=distribution,
                              source=f"lo: {lo_source}; hi: {hi_source}", scales=scales)


def load_uncertainty(path: str | Path, _depth: int = 0) -> Uncertainty:
    """Load and validate an uncertainty file.

    Parameters
    ----------
    path
        A ``tuning/uncertainty.toml``-like file.

    Raises
    ------
    InputError
        One line naming the file, the key and the value: unknown or missing keys, NaN, lo >= hi, a factor range
        without 1 or an offset range without 0, an end that puts the key outside its model range, a key that is
        not a numeric key of the named model file (or a model file that does not load), a key the controller is
        calibrated to (:data:`~shfes_opt.components.sensor.CALIBRATED_KEYS`: varying it varies nothing).

    ``[base] extends = "other.toml"`` (relative to this file, the same model) takes that file's parameters first
    and adds this file's; the ``sha256`` is then of both files' hashes.
    """
    top, record, digest, name, description = open_parameter_file(path, "uncertainty", UNCERTAINTY_RANGES)
    b = top.section("base")
    model_name = b.string("model")
    extends = b.string("extends") if b.has("extends") else None
    inherited: tuple[UncertainParameter, ...] = ()
    inherited_record: tuple[Provenance, ...] = ()
    if extends is not None:
        if _depth >= MAX_EXTENDS:
            raise b.error("extends", extends, f"extends more than {MAX_EXTENDS} files deep (a cycle?)")
        parent_path = Path(path).parent / extends
        if not parent_path.is_file():
            raise b.error("extends", extends, f"is not a file (a name relative to {Path(path).parent})")
        parent = load_uncertainty(parent_path, _depth + 1)
        if parent.model != model_name:
            raise b.error("extends", extends, f"varies {parent.model}, not {model_name}")
        inherited, inherited_record = parent.parameters, parent.provenance
        digest = hashlib.sha256(f"{digest} extends {parent.sha256}".encode()).hexdigest()
    b.done()
    try:
        model = load_model(named_file(model_name))
    except InputError as exc:
        raise b.error("model", model_name, f"does not load: {exc}") from None
    base = file_numbers(model)
    params = top.section("parameters")
    keys = params.keys()
    if not keys:
        raise params.table_error("names no parameter to vary")
    again = [k for k in keys if k in {q.key for q in inherited}]
    if again:
        raise params.error(again[0], again[0], f"is varied by {extends} already (an extending file adds keys)")
    parameters = inherited + tuple(_read_parameter(params, key, base, model_name, record) for key in keys)
    params.done()
    top.done()
    return Uncertainty(name=name, description=description, path=str(path), sha256=digest, model=model_name,
                       parameters=parameters, provenance=inherited_record + tuple(record))
