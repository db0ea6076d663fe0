"""The command line of a script that writes generated blocks of Markdown files between markers."""
from __future__ import annotations

import argparse
import re
from collections.abc import Callable
from pathlib import Path

#: What a block is called -> its start marker, end marker and generator.
Blocks = dict[str, tuple[str, str, Callable[[], str]]]


def block_main(description: str, blocks: Blocks) -> None:
    """Print every block, or with ``--update FILE ...`` rewrite the blocks each FILE has markers for."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--update", type=Path, nargs="+", metavar="FILE",
                        help=f"rewrite the {' and '.join(blocks)} in these files")
    args = parser.parse_args()
    texts: dict[str, str] = {}

    def text(what: str) -> str:
        if what not in texts:
            texts[what] = blocks[what][2]()
        return texts[what]

    if args.update is None:
        print("\n\n".join(text(what) for what in blocks))
        return
    for path in args.update:
        document = path.read_text()
        present = [what for what, (start, end, _) in blocks.items() if start in document and end in document]
        if not present:
            markers = ", ".join(f"{start} ... {end}" for start, end, _ in blocks.values())
            raise SystemExit(f"{path}: no block markers found ({markers}); add them where the block belongs")
        for what in present:
            start, end = blocks[what][:2]
            document = re.sub(re.escape(start) + r".*?" + re.escape(end), lambda _: f"{start}\n{text(what)}\n{end}",
                              document, flags=re.S)
        path.write_text(document)
        print(f"updated the {' and '.join(present)} in {path}")
