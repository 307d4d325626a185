"""``shfes-report``: one self-contained HTML page for a result folder (issue 19, item 4).

:func:`~shfes_opt.report.folder.read_folder` reads the folder (its kind decided from its files),
:func:`~shfes_opt.report.html.render` writes the page, :func:`write_report` both, atomically.
"""

from __future__ import annotations

from pathlib import Path

from shfes_opt.output.files import write_bytes_atomic
from shfes_opt.report.folder import ResultFolder, read_folder
from shfes_opt.report.html import render

__all__ = ["ResultFolder", "read_folder", "render", "write_report", "REPORT_NAME"]

#: The page's name inside the folder when no other place is given.
REPORT_NAME = "report.html"


def write_report(folder: str | Path, out: str | Path | None = None) -> Path:
    """Read the result folder ``folder``, render its page and write it to ``out`` (default ``folder/report.html``)
    whole or not at all; returns the page's path."""
    target = Path(out) if out is not None else Path(folder) / REPORT_NAME
    result = read_folder(folder, skip=(target, Path(folder) / REPORT_NAME))     # never an earlier page
    page = render(result)
    write_bytes_atomic(target, page.encode("utf-8"))
    return target
