"""Table 3 of the paper: NYUv2 TEST, semi-dense emulated training vs 500-point sparse training.

Semi-dense: train on Felzenszwalb-emulated sensors made from the real sensor depth (no ground
truth), test with the real ``rawDepths`` as input against ``depths``. Sparse: the Ma & Karaman
h5 files with 500 uniformly sampled points. RMSE in metres, delta in percent, as in the paper.

    python recipes/nyu_sampling.py --data-root /data/nyuv2 --sparse-root /data/nyudepthv2
    python recipes/nyu_sampling.py            # smoke run on the embedded sample
"""
from functools import partial
from pathlib import Path

from dmzoo.data import NYUv2DataModule
from dmzoo.reproduce import (Experiment, recipe_parser, resolve_budget, run_experiments,
                             smoke_datamodule, write_table)

HERE = Path(__file__).resolve().parent
METRICS = {"RMSE": ("rmse", 1.0), "rel": ("rel", 1.0), "delta_1.25": ("delta_1.25", 100.0),
           "delta_1.25^2": ("delta_1.25^2", 100.0), "delta_1.25^3": ("delta_1.25^3", 100.0)}
SETTINGS = ("semi-dense", "sparse")


def main(argv=None) -> str:
    parser = recipe_parser(__doc__.splitlines()[0], epochs=100, batch_size=8)
    parser.add_argument("--sparse-root", type=Path, default=None,
                        help="the Ma & Karaman nyudepthv2 folder (default: --data-root)")
    args = resolve_budget(parser.parse_args(argv), "nyu_sampling")
    if args.smoke:
        data = {"semi-dense": partial(smoke_datamodule, args.batch_size, emulator="felzenszwalb"),
                "sparse": partial(smoke_datamodule, args.batch_size, emulator="uniform")}
    else:
        common = dict(batch_size=args.batch_size, num_workers=args.num_workers)
        data = {"semi-dense": partial(NYUv2DataModule, args.data_root, protocol="semi_dense", **common),
                "sparse": partial(NYUv2DataModule, args.sparse_root or args.data_root,
                                  protocol="sparse", **common)}
    experiments = [Experiment(s, dict(model="dm_lrn_b4", pretrained=args.pretrained,
                                      loss="pairwise_log_l1", align_median=True), data[s])
                   for s in SETTINGS]
    results = run_experiments(experiments, args.out, args)
    # The paper prints both settings in one row; dmzoo's row puts each run under its half.
    merged = {"DM-LRN": {f"{s} {k}": results[s][k] for s in SETTINGS for k in results[s]}}
    columns = {f"{s} {c}": (f"{s} {key}", factor) for s in SETTINGS for c, (key, factor) in METRICS.items()}
    table = write_table(args.out, "nyu_test", merged, paper_rows={"DM-LRN": "DM-LRN"}, smoke=args.smoke,
                        paper_file=HERE / "paper_results.yaml", columns=columns)
    print(table)
    return table


if __name__ == "__main__":
    main()
