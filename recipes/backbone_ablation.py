"""Appendix B of the paper: EfficientNet B0 to B4, with and without decoder modulation.

Trains LRN and DM-LRN with each backbone on Matterport3D, tests them, and plots RMSE against
the backbone (``rmse_vs_backbone.png``). The paper gives this only as a figure, without numbers:
RMSE falls as the backbone grows, and DM-LRN is below LRN everywhere but at B3.

    python recipes/backbone_ablation.py --data-root /data/matterport3d
    python recipes/backbone_ablation.py            # smoke run on the embedded sample
    python recipes/backbone_ablation.py --data-root /data/matterport3d --checkpoint release_files/
"""
import csv
from functools import partial
from pathlib import Path

from dmzoo.data import MatterportDataModule
from dmzoo.reproduce import (SMOKE_HEADER, Experiment, recipe_parser, resolve_budget,
                             run_experiments, smoke_datamodule)

BACKBONES = ["b0", "b1", "b2", "b3", "b4"]
VARIANTS = {"LRN": "lrn", "DM-LRN": "dm_lrn"}


def plot(results: dict, path: Path, smoke: bool) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6), constrained_layout=True)
    for label in VARIANTS:
        ax.plot([b.upper() for b in BACKBONES], [results[f"{label} {b}"]["rmse"] for b in BACKBONES],
                marker="o", label=label)
    ax.set_xlabel("EfficientNet backbone")
    ax.set_ylabel("RMSE (m)")
    ax.set_title("Matterport3D TEST" + ("\n" + SMOKE_HEADER if smoke else ""), fontsize=9)
    ax.legend()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> str:
    parser = recipe_parser(__doc__.splitlines()[0], epochs=100, batch_size=8)
    args = resolve_budget(parser.parse_args(argv), "backbone_ablation")
    if args.smoke:
        data = partial(smoke_datamodule, args.batch_size)
    else:
        data = partial(MatterportDataModule, args.data_root, batch_size=args.batch_size,
                       num_workers=args.num_workers)
    experiments = [Experiment(f"{label} {b}", dict(model=f"{variant}_{b}", pretrained=args.pretrained,
                                                   loss="pairwise_log_l1", align_median=True), data)
                   for label, variant in VARIANTS.items() for b in BACKBONES]
    results = run_experiments(experiments, args.out, args)
    with open(args.out / "results.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["backbone", *[f"{label} RMSE" for label in VARIANTS]])
        for b in BACKBONES:
            writer.writerow([b.upper(), *[f"{results[f'{label} {b}']['rmse']:.6f}" for label in VARIANTS]])
    lines = ["### Appendix B: RMSE (m) vs backbone, Matterport3D TEST"
             + (f" ({SMOKE_HEADER})" if args.smoke else ""), "",
             "| backbone | " + " | ".join(VARIANTS) + " | DM-LRN - LRN |", "|---|---:|---:|---:|"]
    for b in BACKBONES:
        lrn, dm = results[f"LRN {b}"]["rmse"], results[f"DM-LRN {b}"]["rmse"]
        lines.append(f"| {b.upper()} | {lrn:.3f} | {dm:.3f} | {dm - lrn:+.3f} |")
    lines += ["", "The paper reports this ablation as a figure without numbers (see its Appendix B)."]
    table = "\n".join(lines) + "\n"
    (args.out / "results.md").write_text(table)
    plot(results, args.out / "rmse_vs_backbone.png", args.smoke)
    print(table)
    return table


if __name__ == "__main__":
    main()
