"""Table 2 of the paper: models trained on Matterport3D, tested on ScanNet (cross-dataset).

The runs are the shipped configs of Table 1: ``matterport_dm_lrn_b4`` and the comparison models
trained by their official procedures (``matterport_van_gansbeke2019``, ``matterport_msg_chn``),
tested on the paper's ScanNet test subset: 20 % of the scenes, and from every run of 20
consecutive frames the sharpest (variance of the Laplacian) and the largest file. Huang et al.'s
and Zhang et al.'s rows are quoted; ``--checkpoint mp3d`` also tests Huang et al.'s released
weights.

    python -m dmzoo.recipes.scannet_cross --data-root /data/matterport3d --scannet-root /data/scannet
    python -m dmzoo.recipes.scannet_cross            # smoke run on the embedded sample
    python -m dmzoo.recipes.scannet_cross --data-root /data/matterport3d --scannet-root /data/scannet --checkpoint mp3d
"""
from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path

from dmzoo.recipes.mp3d_table import RELEASED_ONLY
from dmzoo.reproduce import Experiment, recipe_parser, resolve_budget, resolve_config, run_experiments, write_table

#: Run name (the paper's row) -> its shipped config, trained on Matterport3D.
RUNS = {"DM-LRN": "matterport_dm_lrn_b4", "Gansbeke et al.": "matterport_van_gansbeke2019",
        "Li et al.": "matterport_msg_chn"}


def experiments(args: argparse.Namespace) -> list[Experiment]:
    runs = dict(RUNS, **(RELEASED_ONLY if args.checkpoint else {}))
    if args.data_root is None:
        return [Experiment(name, config) for name, config in runs.items()]
    from dmzoo.data import ScanNetDataModule

    overrides = {"data.init_args.root": str(args.data_root)}

    def test_data(config: str) -> partial:
        data = resolve_config(config, {**args.overrides, **overrides})["data"]["init_args"]
        return partial(ScanNetDataModule, args.scannet_root, image_size=(256, 320), resize_mode=args.scannet_resize,
                       batch_size=data.get("eval_batch_size") or data["batch_size"], num_workers=data["num_workers"])

    return [Experiment(name, config, overrides, test_datamodule=test_data(config)) for name, config in runs.items()]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = recipe_parser(__doc__.splitlines()[0])
    parser.add_argument("--scannet-root", type=Path, default=None, help="ScanNet SensReader exports")
    parser.add_argument("--scannet-resize", choices=("stretch", "crop"), default="stretch",
                        help="how ScanNet's 4:3 frames reach 256x320: stretch (default, the whole frame) or "
                             "crop (the centred 4:5 window, undistorted)")
    args = resolve_budget(parser.parse_args(argv), "scannet_cross")
    if not args.smoke and args.scannet_root is None:
        parser.error("--scannet-root is required with --data-root (train on Matterport3D, test on ScanNet)")
    return args


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    results = run_experiments(experiments(args), args.out, args)
    table = write_table(args.out, "scannet_test", results, paper_rows={n: n for n in results}, smoke=args.smoke)
    print(table)
    return table


if __name__ == "__main__":
    main()
