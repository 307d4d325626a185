"""``shfes-report``: one self-contained HTML page for a result folder.

    shfes-report DIR [--out FILE]

DIR is a result folder: a tuning result (shfes-tune), a gain schedule (shfes-schedule), a speed sweep
(shfes-analyze --sweep), a simulation (shfes-simulate), a Monte Carlo certificate (shfes-robust), a worst-case
search (shfes-worst), a check, an analysis or a study; its kind is decided from the files it holds. The page shows
the kind and the command that wrote it (where a regenerate.sh records it), the key tables of its JSON, the claims
and what checked them, the model and its assumed values, every PNG of the folder embedded, and the files'
SHA-256. Plain HTML5 with inline CSS: no JavaScript, no external resources. Written atomically to DIR/report.html
or FILE.

Exit status: 0 written; 2 bad input (not a result folder, an unreadable file, an unusable --out: one line);
3 the page could not be made.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shfes_opt.cli import Parser, UsageError, run, stage
from shfes_opt.inputs.params import FILE_KEY, InputError
from shfes_opt.output.files import write_bytes_atomic
from shfes_opt.report import REPORT_NAME
from shfes_opt.report import html as report_html
from shfes_opt.report.folder import read_folder


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="shfes-report", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", metavar="DIR", help="result folder")
    p.add_argument("--out", metavar="FILE", help=f"the page (default: DIR/{REPORT_NAME})")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``shfes-report``: 0 written, 2 bad input, 3 the page could not be made."""
    args = _parser().parse_args(argv)
    return run("shfes-report", lambda: _main(args))


def _check_out(out: Path) -> None:
    """Refuse an unusable --out before anything is read."""
    if out.name in ("", ".", ".."):
        raise UsageError(f"--out = {out}: name a file, not {out.name or 'the root'}")
    if out.is_dir():
        raise UsageError(f"--out = {out}: is a folder; name the page's file")
    if out.exists() and not out.is_file():
        raise UsageError(f"--out = {out}: exists and is not a regular file")
    parent = out.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"--out = {out}: {parent} is a file, not a folder")


def _main(args) -> int:
    folder = Path(args.folder)
    if not folder.is_dir():
        raise InputError(folder, FILE_KEY, str(folder), "is not a folder (give a result folder)")
    out = Path(args.out) if args.out is not None else folder / REPORT_NAME
    _check_out(out)
    result = read_folder(folder, skip=(out, folder / REPORT_NAME))     # never an earlier page
    with stage("rendering the page"):
        page = report_html.render(result).encode("utf-8")
    try:
        write_bytes_atomic(out, page)
    except OSError as exc:
        raise UsageError(f"--out = {out}: cannot be written: {exc.strerror or exc}") from None
    print(f"{folder} ({result.kind.name}{', robust' if result.robust else ''}): {len(result.pngs)} figures, "
          f"{len(page)} bytes -> {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
