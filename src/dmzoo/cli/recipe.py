"""``dmzoo recipe NAME [ARGS]``: reproduce a table of the paper with one of :mod:`dmzoo.recipes`."""
from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence


def main(argv: Sequence[str]) -> int:
    """``dmzoo recipe NAME [ARGS]``: run one of :mod:`dmzoo.recipes`; returns the exit status."""
    from dmzoo.recipes import RECIPES

    if not argv or argv[0] not in RECIPES:
        listing = "\n".join(f"  {name:<20} {text}" for name, text in RECIPES.items())
        given = f"unknown recipe {argv[0]!r}" if argv and not argv[0].startswith("-") else "name a recipe"
        print(f"usage: dmzoo recipe NAME [--help | ARGS]\ndmzoo recipe: error: {given}; recipes:\n{listing}",
              file=sys.stderr)
        return 2
    importlib.import_module(f"dmzoo.recipes.{argv[0]}").main(list(argv[1:]))
    return 0
