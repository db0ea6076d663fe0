"""Appendix A of the paper: the six single-term losses, on Matterport3D TEST or KITTI VALIDATION.

    python recipes/loss_ablation.py --dataset matterport --data-root /data/matterport3d
    python recipes/loss_ablation.py --dataset kitti --data-root /data/kitti_depth --raw-root /data/kitti_raw
    python recipes/loss_ablation.py --dataset kitti          # smoke run on the embedded sample
"""
from functools import partial
from pathlib import Path

from dmzoo.data import KittiDepthCompletionDataModule, MatterportDataModule
from dmzoo.reproduce import (Experiment, recipe_parser, resolve_budget, run_experiments,
                             smoke_datamodule, write_table)

HERE = Path(__file__).resolve().parent
LOSSES = ["l1", "l2", "log_l1", "log_l2", "pairwise_log_l1", "pairwise_log_l2"]
#: Per dataset: the paper's table, the model and the metric set.
SETTINGS = {"matterport": dict(table="mp3d_loss_ablation", model="dm_lrn_b4", metrics="indoor"),
            "kitti": dict(table="kitti_loss_ablation", model="dm_lrn_b4", metrics="kitti")}


def main(argv=None) -> str:
    parser = recipe_parser(__doc__.splitlines()[0], epochs=100, batch_size=8)
    parser.add_argument("--dataset", choices=sorted(SETTINGS), default="matterport")
    parser.add_argument("--raw-root", type=Path, default=None, help="KITTI raw colour frames")
    args = parser.parse_args(argv)
    args = resolve_budget(args, f"loss_ablation_{args.dataset}")
    setting = SETTINGS[args.dataset]
    if args.smoke:
        data = partial(smoke_datamodule, args.batch_size)
    elif args.dataset == "kitti":
        data = partial(KittiDepthCompletionDataModule, args.data_root, args.raw_root,
                       batch_size=args.batch_size, num_workers=args.num_workers)
    else:
        data = partial(MatterportDataModule, args.data_root, batch_size=args.batch_size,
                       num_workers=args.num_workers)
    experiments = [Experiment(loss, dict(model=setting["model"], pretrained=args.pretrained, loss=loss,
                                         metrics=setting["metrics"],
                                         # scale-free pairwise losses: pin the scale to the sensor
                                         align_median=loss.startswith("pairwise")), data)
                   for loss in LOSSES]
    results = run_experiments(experiments, args.out, args)
    table = write_table(args.out, setting["table"], results, paper_rows={n: n for n in LOSSES},
                        smoke=args.smoke,
                        paper_file=HERE / "paper_results.yaml",
                        digits=2 if args.dataset == "kitti" else 3)
    print(table)
    return table


if __name__ == "__main__":
    main()
