"""Appendix A of the paper: the six single-term losses, on Matterport3D TEST or KITTI VALIDATION.

Each run is the dataset's shipped config (``matterport_dm_lrn_b4`` or ``kitti_log_l2``) with
its loss replaced.

    python -m dmzoo.recipes.loss_ablation --dataset matterport --data-root /data/matterport3d
    python -m dmzoo.recipes.loss_ablation --dataset kitti --data-root /data/kitti_depth --raw-root /data/kitti_raw
    python -m dmzoo.recipes.loss_ablation --dataset kitti          # smoke run on the embedded sample
"""
from __future__ import annotations

import argparse
from pathlib import Path

from dmzoo.reproduce import Experiment, recipe_parser, resolve_budget, run_experiments, write_table

LOSSES = ["l1", "l2", "log_l1", "log_l2", "pairwise_log_l1", "pairwise_log_l2"]
#: Per dataset: the paper's table and the shipped config.
SETTINGS = {"matterport": dict(table="mp3d_loss_ablation", config="matterport_dm_lrn_b4"),
            "kitti": dict(table="kitti_loss_ablation", config="kitti_log_l2")}


def experiments(args: argparse.Namespace) -> list[Experiment]:
    data: dict[str, str] = {}
    if args.data_root is not None:
        data["data.init_args.root"] = str(args.data_root)
        if args.dataset == "kitti" and args.raw_root is not None:
            data["data.init_args.raw_root"] = str(args.raw_root)
    # scale-free pairwise losses: pin the scale to the sensor
    return [Experiment(loss, SETTINGS[args.dataset]["config"],
                       {**data, "model.init_args.loss": loss,
                        "model.init_args.align_median": loss.startswith("pairwise")})
            for loss in LOSSES]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = recipe_parser(__doc__.splitlines()[0])
    parser.add_argument("--dataset", choices=sorted(SETTINGS), default="matterport")
    parser.add_argument("--raw-root", type=Path, default=None, help="KITTI raw colour frames")
    args = parser.parse_args(argv)
    return resolve_budget(args, f"loss_ablation_{args.dataset}")


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    results = run_experiments(experiments(args), args.out, args)
    table = write_table(args.out, SETTINGS[args.dataset]["table"], results, paper_rows={n: n for n in LOSSES},
                        smoke=args.smoke, digits=2 if args.dataset == "kitti" else 3)
    print(table)
    return table


if __name__ == "__main__":
    main()
