"""The base of every result object: the numbers as attributes, :meth:`~Result.summary` (a JSON-ready dict),
:meth:`~Result.files` (the result folder's files as name -> bytes), :meth:`~Result.save` (that folder, whole or
not at all, one writer at a time) and :meth:`~Result.plot` (matplotlib figures by file name, never shown)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from shfes_opt.output.files import save_folder


class Result:
    """Mixin of the result objects (frozen dataclasses): :meth:`save` writes :meth:`files` as one folder."""

    def summary(self) -> dict[str, Any]:  # pragma: no cover - every result defines it
        raise NotImplementedError

    def files(self) -> dict[str, bytes]:  # pragma: no cover - every result defines it
        raise NotImplementedError

    def plot(self) -> dict[str, Any]:  # pragma: no cover - every result defines it
        raise NotImplementedError

    def save(self, folder: str | Path) -> Path:
        """Write the result folder: built beside ``folder`` and swapped in whole, one writer at a time
        (:func:`shfes_opt.output.files.save_folder`); NaN or infinity is refused before anything is written.
        Returns the folder."""
        return save_folder(folder, self.files())
