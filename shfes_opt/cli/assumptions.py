"""``python -m shfes_opt.cli.assumptions [MODEL]``: print a model's assumed values as a Markdown table.

docs/assumptions.md's table is this command's output for the default model (a test keeps them in step).
"""

from __future__ import annotations

import sys

from shfes_opt.cli import run
from shfes_opt.control.controller import load_controller
from shfes_opt.inputs.data import DEFAULT_MODEL
from shfes_opt.inputs.model import load_model
from shfes_opt.tuning.spec import load_spec


def assumption_table(path: str = str(DEFAULT_MODEL)) -> str:
    """Markdown table of every ``assumed`` entry of a model file: key, value, reason."""
    return _table(load_model(path).assumptions())


def controller_assumption_table(path: str) -> str:
    """Markdown table of every ``assumed`` entry of a controller file (the digital implementation)."""
    return _table([p for p in load_controller(path).provenance if p.kind == "assumed"])


def spec_assumption_table(path: str) -> str:
    """Markdown table of every ``assumed`` entry of a tuning specification."""
    return _table([p for p in load_spec(path).provenance if p.kind == "assumed"])


def _table(entries: list) -> str:
    rows = ["| key | value | reason |", "|---|---|---|"]
    for p in entries:
        value = p.value if not isinstance(p.value, list) else ", ".join(f"{v:g}" for v in p.value)
        reason = p.source.split(":", 1)[1].strip().replace("|", "/")
        rows.append(f"| `{p.key}` | {value:g} | {reason} |" if isinstance(value, float)
                    else f"| `{p.key}` | {value} | {reason} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """``assumptions [MODEL]`` prints the model's table; ``--controller FILE`` a controller's; ``--spec FILE``
    a tuning specification's."""
    args = sys.argv[1:] if argv is None else argv

    def body() -> int:
        if args[:1] == ["--controller"] and len(args) == 2:
            print(controller_assumption_table(args[1]))
        elif args[:1] == ["--spec"] and len(args) == 2:
            print(spec_assumption_table(args[1]))
        else:
            print(assumption_table(*args[:1]))
        return 0
    return run("assumptions", body)


if __name__ == "__main__":
    sys.exit(main())
