"""``dmzoo models`` and ``dmzoo configs``: what the zoo holds, the models and the shipped configs."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path


def models(argv: Sequence[str]) -> int:
    """``dmzoo models [--pretrained] [PATTERN]``: the registered models, or the pretrained tags with
    the licence of their weights, what they were trained on and where they download from."""
    from dmzoo.models import list_models, pretrained_info

    parser = argparse.ArgumentParser(prog="dmzoo models", description="The models of the zoo and their trained "
                                     "weights.")
    parser.add_argument("pattern", nargs="?", default="*", help="shell-style pattern of the names (e.g. 'dm_lrn_*')")
    parser.add_argument("--pretrained", action="store_true",
                        help="list the trained weights (TAG) instead, each with its licence and source")
    args = parser.parse_args(list(argv))
    if not args.pretrained:
        print("\n".join(list_models(args.pattern)))
        return 0
    licences = list_models(args.pattern, pretrained=True, licences=True)
    width = max(map(len, licences), default=0) + 2
    for name, licence in licences.items():
        info = pretrained_info(name)
        print(f"{name:<{width}}licence: {licence}; trained on {info.trained_on}; {info.url}")
    return 0


def configs(argv: Sequence[str]) -> int:
    """``dmzoo configs list | copy NAME DEST``: the shipped configs; returns the exit status."""
    from dmzoo.recipes import CONFIG_DIR, list_configs

    parser = argparse.ArgumentParser(prog="dmzoo configs", description="The configs that ship with dmzoo.")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("list", help="print each shipped config's name and its first comment line")
    copy = commands.add_parser("copy", help="write a shipped config to a file, to edit")
    copy.add_argument("name", help="a shipped config's name (see 'dmzoo configs list')")
    copy.add_argument("dest", type=Path, help="the file, or a folder to put NAME.yaml in")
    copy.add_argument("--force", action="store_true", help="overwrite an existing file")
    args = parser.parse_args(list(argv))
    if args.command == "list":
        for name in list_configs():
            first = (CONFIG_DIR / f"{name}.yaml").read_text().splitlines()[0].lstrip("# ")
            print(f"{name:<24} {first}")
        return 0
    if args.name not in list_configs():
        print(f"dmzoo configs: error: no shipped config {args.name!r}; shipped configs: "
              f"{', '.join(list_configs())}", file=sys.stderr)
        return 2
    dest = args.dest / f"{args.name}.yaml" if args.dest.is_dir() else args.dest
    if dest.exists() and not args.force:
        print(f"dmzoo configs: error: {dest} exists; pass --force to overwrite it", file=sys.stderr)
        return 2
    dest.write_text((CONFIG_DIR / f"{args.name}.yaml").read_text())
    print(f"wrote {dest}")
    return 0
