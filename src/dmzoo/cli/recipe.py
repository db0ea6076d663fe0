"""``dmzoo recipe NAME [ARGS]``: reproduce a table of the paper with one of :mod:`dmzoo.recipes`."""
from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence


def main(argv: Sequence[str]) -> int:
    """``dmzoo recipe NAME [ARGS]``: run one of :mod:`dmzoo.recipes`; returns the exit status (2: an
    error the user can fix, such as a model reference that does not resolve, printed as one line)."""
    from dmzoo.recipes import RECIPES

    if not argv or argv[0] not in RECIPES:
        listing = "\n".join(f"  {name:<20} {text}" for name, text in RECIPES.items())
        given = f"unknown recipe {argv[0]!r}" if argv and not argv[0].startswith("-") else "name a recipe"
        print(f"usage: dmzoo recipe NAME [--help | ARGS]\ndmzoo recipe: error: {given}; recipes:\n{listing}",
              file=sys.stderr)
        return 2
    from dmzoo.cli.options import report_error
    from dmzoo.lightning_cli import user_error

    try:
        importlib.import_module(f"dmzoo.recipes.{argv[0]}").main(list(argv[1:]))
    except Exception as error:  # what the user can fix (a model reference, the data) is one line
        cause = user_error(error)
        if cause is None:
            raise
        return report_error(f"recipe {argv[0]}", cause)
    return 0
