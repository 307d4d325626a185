"""The input files that ship with the package, and how a file is named inside another file.

The default model (``models/``), the tuning specifications, start controllers and scenarios (``tuning/``) and the
committed controllers other files start from (``results/tune-5000/controller.toml``, the committed schedule) are
package data: ``shfes_opt/data/`` holds them (in a source checkout as links to the project's top-level folders,
in an installed wheel as copies), read through :mod:`importlib.resources`, so the commands work from any folder.

Names inside files (a claims table's model, a scenario's controller, a spec's start) are relative to that data
root, e.g. ``models/shfes-100kwh.toml``: two checkouts and an installed wheel record and find the same file. A
file outside it is recorded by its absolute path. Paths a user gives on the command line or to the API are
ordinary paths, relative to the working folder.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

#: The package's data root: ``models/``, ``tuning/`` and ``results/`` below it.
DATA = Path(str(resources.files("shfes_opt") / "data"))
#: The top-level folders of the data root.
DATA_FOLDERS = ("models", "tuning", "results")
#: The default plant description.
DEFAULT_MODEL = DATA / "models" / "shfes-100kwh.toml"
#: The default tuning specification of ``shfes-tune``.
DEFAULT_SPEC = DATA / "tuning" / "full-speed.toml"
#: The default specification of ``shfes-schedule``.
SCHEDULE_SPEC = DATA / "tuning" / "schedule.toml"


def record_name(path: str | Path) -> str:
    """How ``path`` is named inside a file: relative to the data root when it lies in one of its folders (in a
    checkout, the project's ``models/``, ``tuning/`` or ``results/``), else its absolute path."""
    p = Path(path).resolve()
    for folder in DATA_FOLDERS:
        root = (DATA / folder).resolve()
        if p.is_relative_to(root):
            return (Path(folder) / p.relative_to(root)).as_posix()
    return str(p)


def named_file(name: str | Path) -> Path:
    """The file a name inside a file means: absolute as given, else relative to the data root."""
    p = Path(name)
    return p if p.is_absolute() else DATA / p

