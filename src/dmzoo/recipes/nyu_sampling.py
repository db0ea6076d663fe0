"""Table 3 of the paper: NYUv2 TEST, semi-dense emulated training vs 500-point sparse training.

Both runs train on the raw NYUv2 video frames (``nyuv2_raw``) with no ground truth and test on
the 654 labelled test frames. Semi-dense (shipped config ``nyuv2_semi_dense``): Felzenszwalb-
emulated sensors made from the raw depth (``--corruption blurred_noise``: the authors' released
corruption instead), tested with the real ``rawDepths`` as input against ``depths``. Sparse
(``nyuv2_sparse``): 500 uniformly sampled points of the raw depth, tested with 500 seeded points
of ``rawDepths``; ``--sparse-source ma_karaman`` trains and tests on Ma & Karaman's h5 files
instead (``nyuv2_sparse_ma_karaman``, DM-LRN only). RMSE in metres, delta in percent, as in the paper.

The comparison rows train on the same data by their official procedures ("We use the original
training procedure for further experiments", the paper): Huang et al. (``huang2019``) in the
semi-dense setting, Van Gansbeke et al. ("Gansbeke et al.") and MSG-CHN ("Li et al.") in both
(``nyuv2_semi_dense_<model>``, ``nyuv2_sparse_<model>``).

    python -m dmzoo.recipes.nyu_sampling --data-root /data/nyuv2_raw --labelled-root /data/nyuv2
    python -m dmzoo.recipes.nyu_sampling            # smoke run on the embedded sample
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from dmzoo.reproduce import Experiment, recipe_parser, resolve_budget, run_experiments, write_table

#: Setting -> (its shipped config, the emulator of its smoke run).
SETTINGS = {"semi-dense": ("nyuv2_semi_dense", "felzenszwalb"), "sparse": ("nyuv2_sparse", "uniform")}
#: The paper's row -> (its model, the settings it is trained in); DM-LRN's configs are SETTINGS'.
ROWS = {"DM-LRN": ("dm_lrn_b4", tuple(SETTINGS)), "Huang et al.": ("huang2019", ("semi-dense",)),
        "Gansbeke et al.": ("van_gansbeke2019", tuple(SETTINGS)), "Li et al.": ("msg_chn", tuple(SETTINGS))}


def run_name(row: str, setting: str) -> str:
    """The run of ``row`` in ``setting``: DM-LRN's keep their names (``semi-dense``, ``sparse``)."""
    return setting if row == "DM-LRN" else f"{row} {setting}"


def config_of(row: str, setting: str) -> str:
    """The shipped config of ``row`` in ``setting``."""
    base = SETTINGS[setting][0]
    return base if row == "DM-LRN" else f"{base}_{ROWS[row][0]}"
#: ``--corruption`` -> the semi-dense run's emulator settings.
CORRUPTIONS: dict[str, dict[str, Any]] = {
    "felzenszwalb": {"data.init_args.emulator": "felzenszwalb"},
    "blurred_noise": {"data.init_args.emulator": "blurred_noise",
                      "data.init_args.emulator_kwargs": {"seeding": "frame_index"}},
}


def experiments(args: argparse.Namespace) -> list[Experiment]:
    if args.data_root is None:
        return [Experiment(run_name(row, s), config_of(row, s), {"data.init_args.emulator": SETTINGS[s][1]})
                for row, (_, settings) in ROWS.items() for s in settings]
    raw = {"data.init_args.root": str(args.data_root)}
    if args.labelled_root is not None:
        raw["data.init_args.labelled_root"] = str(args.labelled_root)
    runs = []
    for row, (_, settings) in ROWS.items():
        runs.append(Experiment(run_name(row, "semi-dense"), config_of(row, "semi-dense"),
                               {**raw, **CORRUPTIONS[args.corruption]}))
        if "sparse" not in settings:
            continue
        if args.sparse_source == "ma_karaman":
            if row == "DM-LRN":
                runs.append(Experiment("sparse", "nyuv2_sparse_ma_karaman",
                                       {"data.init_args.root": str(args.sparse_root or args.data_root)}))
        else:
            runs.append(Experiment(run_name(row, "sparse"), config_of(row, "sparse"), dict(raw)))
    return runs


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = recipe_parser(__doc__.splitlines()[0])
    parser.add_argument("--labelled-root", type=Path, default=None,
                        help="the folder of nyu_depth_v2_labeled.mat and splits.mat (the test frames); "
                             "default: the configs' data/nyuv2")
    parser.add_argument("--corruption", choices=sorted(CORRUPTIONS), default="felzenszwalb",
                        help="semi-dense training corruption: felzenszwalb (the paper's text, default) or "
                             "blurred_noise (the authors' released code, seeded by frame index)")
    parser.add_argument("--sparse-source", choices=("sensor", "ma_karaman"), default="sensor",
                        help="sensor (the paper: points of the raw sensor depth, no densified target) or "
                             "ma_karaman (their h5 files: points and target from the filled depth)")
    parser.add_argument("--sparse-root", type=Path, default=None,
                        help="the Ma & Karaman nyudepthv2 folder, for --sparse-source ma_karaman")
    return resolve_budget(parser.parse_args(argv), "nyu_sampling")


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    results = run_experiments(experiments(args), args.out, args)
    # The paper prints both settings in one row; dmzoo's row puts each run under its half. The
    # best-on-validation rows are left out: the two halves have their own best epochs.
    merged = {row: {f"{s} {k}": v for s in SETTINGS if run_name(row, s) in results
                    for k, v in results[run_name(row, s)].items()}
              for row in ROWS if any(run_name(row, s) in results for s in SETTINGS)}
    table = write_table(args.out, "nyu_test", merged, paper_rows={n: n for n in merged}, smoke=args.smoke,
                        protocol=results.protocol, best={})
    print(table)
    return table


if __name__ == "__main__":
    main()
