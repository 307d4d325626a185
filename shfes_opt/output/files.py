"""Result files, written one way: a file is whole or absent, never half-written; a result folder is the previous
one or the new one, never a mixture, and has one writer at a time; NaN and infinity are never written.

- :func:`json_bytes`, :func:`csv_bytes`, :func:`png_bytes`: the one JSON encoder (numpy numbers and arrays as
  JSON numbers and lists, NaN refused), CSV from rows, PNG from a matplotlib figure;
- :func:`save_folder`: a result object's files (name -> bytes) written as a folder under the folder's lock
  (:class:`locked_out_folder`) and swapped in whole (:func:`write_folder`, :class:`building_folder`); the commands
  hold the lock for their whole run (a second writer is refused before anything is computed) and write with
  :func:`write_folder` under it.
"""

from __future__ import annotations

import csv
import ctypes
import json
import math
import os
import shutil
import sys
import tempfile
from io import BytesIO, StringIO
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
from filelock import FileLock, Timeout

from shfes_opt.inputs.params import tomllib


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def json_bytes(obj: Any, *, newline: bool = False) -> bytes:
    """``obj`` as indented JSON (one space), numpy numbers and arrays included; NaN or infinity is refused
    (:class:`NonFiniteOutput` naming the place)."""
    require_finite(obj, "JSON")
    return (json.dumps(obj, indent=1, default=_json_default, allow_nan=False) + ("\n" if newline else "")).encode()


def csv_bytes(rows: Iterable[Mapping[str, Any]], fieldnames: list[str] | None = None) -> bytes:
    """Rows (dicts) as CSV with a header; the columns are ``fieldnames`` or every key in order of appearance."""
    rows = list(rows)
    keys = fieldnames or list(dict.fromkeys(k for r in rows for k in r))
    text = StringIO()
    w = csv.DictWriter(text, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    return text.getvalue().encode()


#: Resolution of the result figures [dots per inch] (the sweep's and the simulator's keep their own, 120 and 80).
FIGURE_DPI = 110


def png_bytes(fig, dpi: int = FIGURE_DPI) -> bytes:
    """A matplotlib figure as PNG bytes at ``dpi`` [dots per inch], its bounding box tight."""
    buf = BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def write_bytes_atomic(path: str | Path, blob: bytes) -> None:
    """Write ``blob`` to ``path`` atomically (temporary file, fsync, rename)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(blob)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())           # mkstemp's 0600 would hide results from other users
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


# ---- result folders: built whole beside the target, swapped into place, one writer at a time ---------------------
class OutFolderError(ValueError):
    """A result folder that cannot be written (one line: the path and why); exit status 2 at the command line."""


def _lock_path(target: Path) -> Path:
    return target.parent / f".{target.name}.lock"


def check_out_folder(target: str | Path) -> Path:
    """Refuse a result folder before anything is computed: ``target`` must not be an existing file nor lie below
    one, and the nearest existing folder on its way must be writable. Returns the target as a Path."""
    t = Path(target)
    if t.name in ("", ".", ".."):
        raise OutFolderError(f"--out = {t}: name a result folder, not {t.name or 'the root'}")
    if t.exists() and not t.is_dir():
        raise OutFolderError(f"--out = {t}: exists and is not a folder")
    parent = t.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutFolderError(f"--out = {t}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutFolderError(f"--out = {t}: {parent} is not a writable folder")
    if t.exists() and not os.access(t, os.W_OK | os.X_OK):
        raise OutFolderError(f"--out = {t}: the folder is not writable")
    return t


class locked_out_folder:
    """Context manager: check ``target`` (:func:`check_out_folder`), create its parent and hold an exclusive lock
    (``.NAME.lock`` beside it) for the whole run, so that a second writer into the same folder is refused at once
    with :class:`OutFolderError` instead of mixing its files with the first one's."""

    def __init__(self, target: str | Path) -> None:
        self.target = check_out_folder(target)
        self._lock = None

    def __enter__(self) -> Path:
        parent = self.target.absolute().parent
        self._made = []                     # the folders this run creates for the lock, removed if left empty
        while not parent.exists():
            self._made.append(parent)
            parent = parent.parent
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutFolderError(f"--out = {self.target}: cannot create {self.target.parent}: "
                                 f"{exc.strerror or exc}") from None
        lock = FileLock(str(_lock_path(self.target)), timeout=0)
        try:
            lock.acquire()
        except Timeout:
            raise OutFolderError(f"--out = {self.target}: another run is writing this folder (lock "
                                 f"{_lock_path(self.target)}); try again when it has finished") from None
        except OSError as exc:
            raise OutFolderError(f"--out = {self.target}: cannot lock {_lock_path(self.target)}: "
                                 f"{exc.strerror or exc}") from None
        self._lock = lock
        _remove_leftovers(self.target)
        return self.target

    def __exit__(self, *exc) -> None:
        if self._lock is None:
            return
        # the lock file goes while it is still held (filelock re-checks the inode after locking, so a peer
        # that opened the old file retries on a new one): nothing of the run is left beside the folder
        try:
            os.unlink(_lock_path(self.target))
        except OSError:
            pass
        self._lock.release()
        self._lock = None
        for folder in self._made:           # a run that wrote nothing leaves no empty folders behind
            try:
                folder.rmdir()
            except OSError:
                break


_TMP_TAG = ".tmp-"


def _remove_leftovers(target: Path) -> None:
    """Temporary folders of an earlier run into ``target`` that was killed (only called under the lock)."""
    for p in target.parent.glob(f".{target.name}{_TMP_TAG}*"):
        shutil.rmtree(p, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths atomically (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):      # EINVAL, ENOSYS, EOPNOTSUPP: the file system cannot exchange
        return False
    raise OSError(err, os.strerror(err), str(b))


class building_folder:
    """Context manager yielding a fresh temporary folder beside ``target``; when the block ends without an error
    the folder replaces ``target`` whole (an atomic exchange where the file system has one: at every moment the
    target is the old folder or the new one), and on an error it is removed and ``target`` is left untouched."""

    def __init__(self, target: str | Path) -> None:
        self.target = Path(target)
        self.tmp: Path | None = None

    def __enter__(self) -> Path:
        self.target.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.target.name}{_TMP_TAG}", dir=self.target.parent))
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        tmp, target = self.tmp, self.target
        if exc_type is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            return
        old = None
        try:
            _fsync_tree(tmp)
            os.chmod(tmp, 0o777 & ~_umask())
            if target.exists():
                if _exchange(tmp, target):          # tmp now holds the previous result
                    shutil.rmtree(tmp, ignore_errors=True)
                    return
                old = Path(tempfile.mkdtemp(prefix=f".{target.name}{_TMP_TAG}old-", dir=target.parent))
                os.rmdir(old)
                os.replace(target, old)
                os.replace(tmp, target)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, target)
        except BaseException:
            if old is not None and old.exists() and not target.exists():
                os.replace(old, target)             # the second rename failed: the previous result goes back
            shutil.rmtree(tmp, ignore_errors=True)
            raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_tree(folder: Path) -> None:
    for p in folder.rglob("*"):
        if p.is_file():
            fd = os.open(p, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


def write_folder(target: str | Path, files: dict[str, bytes]) -> None:
    """Write ``files`` (name -> bytes; a name may hold a subfolder, ``failing/draw-3.toml``) as the folder
    ``target``, whole or not at all (:class:`building_folder`); a JSON, CSV or TOML file holding NaN or infinity
    is refused (:class:`NonFiniteOutput`) before anything is written."""
    for name, blob in files.items():
        require_finite_file(name, blob)
    with building_folder(target) as tmp:
        for name, blob in files.items():
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)     # a name may hold a subfolder
            (tmp / name).write_bytes(blob)


def save_folder(target: str | Path, files: dict[str, bytes]) -> Path:
    """Write a result object's ``files`` as the folder ``target``: under its lock (:class:`locked_out_folder`:
    another writer of the folder is refused), whole or not at all (:func:`write_folder`). Returns the folder. A
    command that holds the lock for its whole run writes with :func:`write_folder` under it instead."""
    with locked_out_folder(target) as out:
        write_folder(out, files)
    return Path(out)


class NonFiniteOutput(ArithmeticError):
    """A result holds NaN or infinity: an evaluation failed somewhere; it is never written or printed."""


def first_nonfinite(obj, where: str = "") -> str | None:
    """The dotted place of the first NaN or infinity in a JSON-like result (dicts, lists, numbers, numpy arrays),
    or None when every number is finite."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            hit = first_nonfinite(v, f"{where}.{k}" if where else str(k))
            if hit is not None:
                return hit
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            hit = first_nonfinite(v, f"{where}[{i}]")
            if hit is not None:
                return hit
    elif isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fc" and not np.isfinite(obj).all():
            return f"{where}[{int(np.flatnonzero(~np.isfinite(obj.ravel()))[0])}]"
    elif isinstance(obj, (float, np.floating, complex, np.complexfloating)):
        if not (math.isfinite(obj.real) and math.isfinite(obj.imag)):
            return where or "(value)"
    return None


def require_finite(obj, what: str) -> None:
    """Raise :class:`NonFiniteOutput` naming the place when ``obj`` holds NaN or infinity."""
    hit = first_nonfinite(obj)
    if hit is not None:
        raise NonFiniteOutput(f"{what}: non-finite value at {hit}")


def require_finite_file(name: str, blob: bytes) -> None:
    """Raise :class:`NonFiniteOutput` when a result file (by its name's extension: JSON, CSV, TOML) holds NaN or
    infinity as a value. The file is parsed, so "inf" or "nan" inside a string (a source, a reason) is prose."""
    if name.endswith(".json"):
        def bad(token: str):
            raise NonFiniteOutput(f"{name}: non-finite value {token}")
        json.loads(blob, parse_constant=bad)
        return
    if name.endswith(".toml"):
        hit = first_nonfinite(tomllib.loads(blob.decode()))
    elif name.endswith(".csv"):
        hit = next((f"row {r + 1}, column {c + 1}" for r, row in enumerate(csv.reader(StringIO(blob.decode())))
                    for c, cell in enumerate(row) if _nonfinite_number(cell)), None)
    else:
        return
    if hit is not None:
        raise NonFiniteOutput(f"{name}: non-finite value at {hit}")


def _nonfinite_number(cell: str) -> bool:
    """A CSV cell that is a number, and not a finite one."""
    try:
        return not math.isfinite(float(cell))
    except ValueError:
        return False
