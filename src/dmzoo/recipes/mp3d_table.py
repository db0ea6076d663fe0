"""Table 1 of the paper: DM-LRN, LRN, LRN + mask (EfficientNet-B4) and the comparison models on Matterport3D TEST.

Each run is a shipped config: ``matterport_dm_lrn_b4``, ``matterport_lrn_b4`` and
``matterport_lrn_mask_b4``; Van Gansbeke et al. ("Gansbeke et al.") and MSG-CHN ("Li et al.")
trained by their official procedures (``matterport_van_gansbeke2019``, ``matterport_msg_chn``) and
by the DM-LRN pipeline (the ``..._ours`` configs, the rows "(ours)"). ``dmzoo fit --config
matterport_dm_lrn_b4 --data.init_args.root /data/matterport3d`` trains the same DM-LRN run. The
rows of Huang et al. and Zhang et al. are quoted from the paper, which quotes Huang et al.;
``--checkpoint mp3d`` also tests Huang et al.'s released Matterport3D weights (``huang2019.mp3d``).

    python -m dmzoo.recipes.mp3d_table --data-root /data/matterport3d --out runs/mp3d_table
    python -m dmzoo.recipes.mp3d_table            # smoke run on the embedded sample
    python -m dmzoo.recipes.mp3d_table --data-root /data/matterport3d --checkpoint mp3d  # the released weights, no training
    python -m dmzoo.recipes.mp3d_table --data-root /data/matterport3d --checkpoint mp3d \
        --checkpoint "Li et al.=runs/li/last.ckpt"    # and your own weights for a comparison row
"""
from __future__ import annotations

import argparse

from dmzoo.reproduce import Experiment, recipe_parser, resolve_budget, run_experiments, write_table

#: Run name -> (its shipped config, its model without the backbone suffix).
RUNS = {"DM-LRN": ("matterport_dm_lrn_b4", "dm_lrn"), "LRN": ("matterport_lrn_b4", "lrn"),
        "LRN + mask": ("matterport_lrn_mask_b4", "lrn_mask")}
#: The comparison models' rows (run name = the paper's row) -> their shipped configs.
COMPARISONS = {"Gansbeke et al.": "matterport_van_gansbeke2019", "Li et al.": "matterport_msg_chn",
               "Gansbeke et al. (ours)": "matterport_van_gansbeke2019_ours",
               "Li et al. (ours)": "matterport_msg_chn_ours"}
#: Rows that only ``--checkpoint`` runs (released weights; the paper quotes their figures).
RELEASED_ONLY = {"Huang et al.": "matterport_huang2019"}


def experiments(args: argparse.Namespace) -> list[Experiment]:
    """The table's runs; ``--backbone`` swaps the EfficientNet size of the DM-LRN family."""
    overrides = {} if args.data_root is None else {"data.init_args.root": str(args.data_root)}
    runs = [Experiment(name, config, dict(overrides) if args.backbone == "b4" else
                       {**overrides, "model.init_args.model": f"{variant}_{args.backbone}"})
            for name, (config, variant) in RUNS.items()]
    runs += [Experiment(name, config, dict(overrides)) for name, config in COMPARISONS.items()]
    if args.checkpoint:
        runs += [Experiment(name, config, dict(overrides)) for name, config in RELEASED_ONLY.items()]
    return runs


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = recipe_parser(__doc__.splitlines()[0])
    parser.add_argument("--backbone", default="b4", help="EfficientNet size (paper: b4)")
    return resolve_budget(parser.parse_args(argv), "mp3d_table")


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    results = run_experiments(experiments(args), args.out, args)
    table = write_table(args.out, "mp3d_test", results, paper_rows={n: n for n in results}, smoke=args.smoke)
    print(table)
    return table


if __name__ == "__main__":
    main()
