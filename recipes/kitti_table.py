"""Table 4 of the paper: DM-LRN-B4 with log L2 on KITTI depth completion (RMSE, MAE, iRMSE, iMAE).

The official test set's ground truth is withheld, so dmzoo's figures are computed on
``val_selection_cropped`` and printed beside the paper's test-server numbers.

    python recipes/kitti_table.py --data-root /data/kitti_depth --raw-root /data/kitti_raw
    python recipes/kitti_table.py            # smoke run on the embedded sample
"""
from functools import partial
from pathlib import Path

from dmzoo.data import KittiDepthCompletionDataModule
from dmzoo.reproduce import (Experiment, recipe_parser, resolve_budget, run_experiments,
                             smoke_datamodule, write_table)

HERE = Path(__file__).resolve().parent


def main(argv=None) -> str:
    parser = recipe_parser(__doc__.splitlines()[0], epochs=100, batch_size=8)
    parser.add_argument("--raw-root", type=Path, default=None, help="KITTI raw colour frames")
    args = resolve_budget(parser.parse_args(argv), "kitti_table")
    if args.smoke:
        # LiDAR-like input: 500 uniformly sampled points instead of semi-dense segments.
        data = partial(smoke_datamodule, args.batch_size, emulator="uniform")
    else:
        data = partial(KittiDepthCompletionDataModule, args.data_root, args.raw_root,
                       batch_size=args.batch_size, num_workers=args.num_workers)
    experiment = Experiment("DM-LRN", dict(model="dm_lrn_b4", pretrained=args.pretrained, loss="log_l2",
                                           metrics="kitti"), data)
    results = run_experiments([experiment], args.out, args)
    table = write_table(args.out, "kitti_test", results, paper_rows={"DM-LRN": "DM-LRN"},
                        smoke=args.smoke, paper_file=HERE / "paper_results.yaml", digits=2,
                        note="dmzoo's figures are on val_selection_cropped; the paper's are from "
                             "KITTI's test server, whose ground truth is withheld.")
    print(table)
    return table


if __name__ == "__main__":
    main()
