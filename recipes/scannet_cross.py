"""Table 2 of the paper: models trained on Matterport3D, tested on ScanNet (cross-dataset).

The ScanNet test subset is the paper's: 20 % of the scenes, and from every run of 20 consecutive
frames the sharpest (variance of the Laplacian) and the largest file.

    python recipes/scannet_cross.py --data-root /data/matterport3d --scannet-root /data/scannet
    python recipes/scannet_cross.py            # smoke run on the embedded sample
    python recipes/scannet_cross.py --data-root /data/matterport3d --scannet-root /data/scannet --checkpoint mp3d
"""
from functools import partial
from pathlib import Path

from dmzoo.data import MatterportDataModule, ScanNetDataModule
from dmzoo.reproduce import (Experiment, recipe_parser, resolve_budget, run_experiments,
                             smoke_datamodule, write_table)

HERE = Path(__file__).resolve().parent


def main(argv=None) -> str:
    parser = recipe_parser(__doc__.splitlines()[0], epochs=100, batch_size=8)
    parser.add_argument("--scannet-root", type=Path, default=None, help="ScanNet SensReader exports")
    args = resolve_budget(parser.parse_args(argv), "scannet_cross")
    if not args.smoke and args.scannet_root is None:
        parser.error("--scannet-root is required with --data-root (train on Matterport3D, test on ScanNet)")
    if args.smoke:
        train = test = partial(smoke_datamodule, args.batch_size)
    else:
        train = partial(MatterportDataModule, args.data_root, batch_size=args.batch_size,
                        num_workers=args.num_workers)
        test = partial(ScanNetDataModule, args.scannet_root, image_size=(256, 320),
                       batch_size=args.batch_size, num_workers=args.num_workers)
    experiment = Experiment("DM-LRN", dict(model="dm_lrn_b4", pretrained=args.pretrained,
                                           loss="pairwise_log_l1", align_median=True),
                            train, test_datamodule=test)
    results = run_experiments([experiment], args.out, args)
    table = write_table(args.out, "scannet_test", results, paper_rows={"DM-LRN": "DM-LRN"},
                        smoke=args.smoke, paper_file=HERE / "paper_results.yaml")
    print(table)
    return table


if __name__ == "__main__":
    main()
