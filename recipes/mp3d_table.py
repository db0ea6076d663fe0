"""Table 1 of the paper: DM-LRN, LRN and LRN + mask (EfficientNet-B4) on Matterport3D TEST.

    python recipes/mp3d_table.py --data-root /data/matterport3d --out runs/mp3d_table
    python recipes/mp3d_table.py            # smoke run on the embedded sample
    python recipes/mp3d_table.py --data-root /data/matterport3d --checkpoint mp3d  # the authors' weights, no training
"""
from functools import partial
from pathlib import Path

from dmzoo.data import MatterportDataModule
from dmzoo.reproduce import (Experiment, recipe_parser, resolve_budget, run_experiments,
                             smoke_datamodule, write_table)

HERE = Path(__file__).resolve().parent
#: The paper's best indoor loss; pairwise losses leave the scale free, so predictions are
#: median-aligned to the sensor at evaluation (no ground truth used).
LOSS = dict(loss="pairwise_log_l1", align_median=True)
RUNS = {"DM-LRN": "dm_lrn", "LRN": "lrn", "LRN + mask": "lrn_mask"}


def main(argv=None) -> str:
    parser = recipe_parser(__doc__.splitlines()[0], epochs=100, batch_size=8)
    parser.add_argument("--backbone", default="b4", help="EfficientNet size (paper: b4)")
    args = resolve_budget(parser.parse_args(argv), "mp3d_table")
    if args.smoke:
        data = partial(smoke_datamodule, args.batch_size)
    else:
        data = partial(MatterportDataModule, args.data_root, batch_size=args.batch_size,
                       num_workers=args.num_workers)
    experiments = [Experiment(name, dict(model=f"{variant}_{args.backbone}", pretrained=args.pretrained,
                                         **LOSS), data)
                   for name, variant in RUNS.items()]
    results = run_experiments(experiments, args.out, args)
    table = write_table(args.out, "mp3d_test", results, paper_rows={n: n for n in RUNS},
                        smoke=args.smoke, paper_file=HERE / "paper_results.yaml")
    print(table)
    return table


if __name__ == "__main__":
    main()
