"""Generate the protocol cards of docs/reproducing.md from the recipes (``make reproducing-doc``).

Each recipe's runs on real data are resolved exactly as ``dmzoo recipe NAME --data-root ...
--protocol`` resolves them, and their cards replace the block between the ``<!-- cards -->``
markers; without ``--update`` the block is printed.
"""
from __future__ import annotations

import importlib
from pathlib import Path

from dmzoo.protocol import format_card
from dmzoo.reproduce import experiment_cards
from generated_block import block_main

#: Recipe (and the arguments of a real-data run) -> its section title.
RECIPES = {
    ("mp3d_table", ()): "Table 1: `mp3d_table`",
    ("scannet_cross", ("--scannet-root", "SCANNET")): "Table 2: `scannet_cross`",
    ("nyu_sampling", ()): "Table 3: `nyu_sampling`",
    ("kitti_table", ()): "Table 4: `kitti_table`",
    ("loss_ablation", ("--dataset", "matterport")): "Appendix A, Table 5: `loss_ablation --dataset matterport`",
    ("loss_ablation", ("--dataset", "kitti")): "Appendix A, Table 6: `loss_ablation --dataset kitti`",
    ("backbone_ablation", ()): "Appendix B: `backbone_ablation`",
}
START, END = "<!-- cards -->", "<!-- /cards -->"


def cards() -> str:
    sections = []
    for (name, extra), title in RECIPES.items():
        recipe = importlib.import_module(f"dmzoo.recipes.{name}")
        args = recipe.parse_args(["--data-root", "DATA", *extra])
        experiments = recipe.experiments(args)
        by_run = experiment_cards(experiments, Path("runs") / name, args)
        sections.append(f"### {title}\n\n{format_card(by_run)}")
    return "\n".join(sections)


def main() -> None:
    block_main(__doc__.splitlines()[0], {"protocol cards": (START, END, cards)})


if __name__ == "__main__":
    main()
