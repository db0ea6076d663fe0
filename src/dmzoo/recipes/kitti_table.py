"""Table 4 of the paper: DM-LRN-B4 with log L2 on KITTI depth completion (RMSE, MAE, iRMSE, iMAE).

The run is the shipped config ``kitti_log_l2``. The official test set's ground truth is withheld,
so dmzoo's figures are computed on ``val_selection_cropped`` and printed beside the paper's
test-server numbers.

    python -m dmzoo.recipes.kitti_table --data-root /data/kitti_depth --raw-root /data/kitti_raw
    python -m dmzoo.recipes.kitti_table            # smoke run on the embedded sample
"""
from __future__ import annotations

import argparse
from pathlib import Path

from dmzoo.reproduce import Experiment, recipe_parser, resolve_budget, run_experiments, write_table


def experiments(args: argparse.Namespace) -> list[Experiment]:
    if args.data_root is None:  # LiDAR-like input: 500 uniformly sampled points
        return [Experiment("DM-LRN", "kitti_log_l2", {"data.init_args.emulator": "uniform"})]
    overrides = {"data.init_args.root": str(args.data_root)}
    if args.raw_root is not None:
        overrides["data.init_args.raw_root"] = str(args.raw_root)
    return [Experiment("DM-LRN", "kitti_log_l2", overrides)]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = recipe_parser(__doc__.splitlines()[0])
    parser.add_argument("--raw-root", type=Path, default=None, help="KITTI raw colour frames")
    return resolve_budget(parser.parse_args(argv), "kitti_table")


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    results = run_experiments(experiments(args), args.out, args)
    table = write_table(args.out, "kitti_test", results, paper_rows={"DM-LRN": "DM-LRN"},
                        smoke=args.smoke, digits=2,
                        note="dmzoo's figures are on val_selection_cropped; the paper's are from "
                             "KITTI's test server, whose ground truth is withheld.")
    print(table)
    return table


if __name__ == "__main__":
    main()
