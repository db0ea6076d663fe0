"""Table 4 of the paper: DM-LRN-B4 with log L2 on KITTI depth completion (RMSE, MAE, iRMSE, iMAE).

The run is the shipped config ``kitti_log_l2``. The official test set's ground truth is withheld,
so dmzoo's figures are computed on ``val_selection_cropped`` and printed beside the paper's
test-server numbers. ``--checkpoint kitti`` tests the released KITTI weights of Van Gansbeke et
al. (row "Gansbeke", ``van_gansbeke2019.kitti``, its test clamp to [0, 85] m) and MSG-CHN (row
"Li et al.", ``msg_chn.kitti``) on the same frames, without training; DM-LRN has no released
KITTI weights (give it yours with ``--checkpoint "DM-LRN=FILE"``). The other rows are quoted.

    python -m dmzoo.recipes.kitti_table --data-root /data/kitti_depth --raw-root /data/kitti_raw
    python -m dmzoo.recipes.kitti_table            # smoke run on the embedded sample
    python -m dmzoo.recipes.kitti_table --data-root /data/kitti_depth --raw-root /data/kitti_raw --checkpoint kitti
"""
from __future__ import annotations

import argparse
from pathlib import Path

from dmzoo.reproduce import Experiment, recipe_parser, resolve_budget, run_experiments, write_table


#: The paper's rows of released KITTI weights -> the overrides that test them (``--checkpoint kitti``).
RELEASED = {"Gansbeke": {"model.init_args.model": "van_gansbeke2019",
                         "model.init_args.model_kwargs": {"max_depth": 85.0}},
            "Li et al.": {"model.init_args.model": "msg_chn", "model.init_args.model_kwargs": {}}}


def experiments(args: argparse.Namespace) -> list[Experiment]:
    if args.data_root is None:  # LiDAR-like input: 500 uniformly sampled points
        overrides = {"data.init_args.emulator": "uniform"}
    else:
        overrides = {"data.init_args.root": str(args.data_root)}
        if args.raw_root is not None:
            overrides["data.init_args.raw_root"] = str(args.raw_root)
    runs = [Experiment("DM-LRN", "kitti_log_l2", dict(overrides))]
    if args.checkpoint:
        runs += [Experiment(row, "kitti_log_l2", {**overrides, **model, "model.init_args.channels_last": False})
                 for row, model in RELEASED.items()]
    return runs


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = recipe_parser(__doc__.splitlines()[0])
    parser.add_argument("--raw-root", type=Path, default=None, help="KITTI raw colour frames")
    return resolve_budget(parser.parse_args(argv), "kitti_table")


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    results = run_experiments(experiments(args), args.out, args)
    table = write_table(args.out, "kitti_test", results, paper_rows={n: n for n in results},
                        smoke=args.smoke, digits=2,
                        note="dmzoo's figures are on val_selection_cropped; the paper's are from "
                             "KITTI's test server, whose ground truth is withheld.")
    print(table)
    return table


if __name__ == "__main__":
    main()
