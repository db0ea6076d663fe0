"""Table 1 of the paper: DM-LRN, LRN and LRN + mask (EfficientNet-B4) on Matterport3D TEST.

Each run is a shipped config (``matterport_dm_lrn_b4``, ``matterport_lrn_b4``,
``matterport_lrn_mask_b4``): ``dmzoo fit --config matterport_dm_lrn_b4 --data.init_args.root
/data/matterport3d`` trains the same DM-LRN run.

    python -m dmzoo.recipes.mp3d_table --data-root /data/matterport3d --out runs/mp3d_table
    python -m dmzoo.recipes.mp3d_table            # smoke run on the embedded sample
    python -m dmzoo.recipes.mp3d_table --data-root /data/matterport3d --checkpoint mp3d  # the authors' weights, no training
"""
from __future__ import annotations

import argparse

from dmzoo.reproduce import Experiment, recipe_parser, resolve_budget, run_experiments, write_table

#: Run name -> (its shipped config, its model without the backbone suffix).
RUNS = {"DM-LRN": ("matterport_dm_lrn_b4", "dm_lrn"), "LRN": ("matterport_lrn_b4", "lrn"),
        "LRN + mask": ("matterport_lrn_mask_b4", "lrn_mask")}


def experiments(args: argparse.Namespace) -> list[Experiment]:
    """The table's runs; ``--backbone`` swaps the EfficientNet size of every model."""
    overrides = {} if args.data_root is None else {"data.init_args.root": str(args.data_root)}
    if args.backbone != "b4":
        return [Experiment(name, config, {**overrides, "model.init_args.model": f"{variant}_{args.backbone}"})
                for name, (config, variant) in RUNS.items()]
    return [Experiment(name, config, overrides) for name, (config, _) in RUNS.items()]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = recipe_parser(__doc__.splitlines()[0])
    parser.add_argument("--backbone", default="b4", help="EfficientNet size (paper: b4)")
    return resolve_budget(parser.parse_args(argv), "mp3d_table")


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    results = run_experiments(experiments(args), args.out, args)
    table = write_table(args.out, "mp3d_test", results, paper_rows={n: n for n in RUNS}, smoke=args.smoke)
    print(table)
    return table


if __name__ == "__main__":
    main()
