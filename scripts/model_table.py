"""Generate the model table and the weights' licences from the registry (``make model-table``).

Counts parameters of every registered model and, with ``--update README.md docs/models.md``,
rewrites the block between the ``<!-- model-table -->`` markers and the one between the
``<!-- weight-licences -->`` markers in each file that has them; without it, prints both. The
licence columns come from each model class's ``code_licence`` and ``weights_licence`` (a
comparison model's code is dmzoo's port, under dmzoo's licence, of code under ``code_licence``),
the weights' only where the model has trained weights (a pretrained tag); the licence list
groups every tag by ``dmzoo.list_models(pretrained=True, licences=True)``.
"""
from __future__ import annotations

from importlib.metadata import metadata

import dmzoo
import torch

from dmzoo.models import DRIVE_TAGS, HUB_TAGS, VARIANTS, ComparisonNet
from dmzoo.models.prompt_da import VARIANTS as PROMPT_DA_VARIANTS
from generated_block import block_main

#: The authors' parameter counts, millions, counted from their released code; "LRN + mask" was
#: not counted.
AUTHORS = {"dm_lrn": (9.182, 11.688, 12.799, 15.711, 22.369),
           "lrn": (4.126, 6.632, 7.743, 10.654, 17.313)}
DESCRIPTION = {"lrn": "RGB + depth in, plain LRN decoder",
               "lrn_mask": "RGB + depth + mask in, plain LRN decoder",
               "dm_lrn": "RGB + depth in, decoder modulated by the mask (the paper's model)",
               "dm_lrn_lite": "DM-LRN with a half-resolution mask encoder and separable SPADE "
                              "(not in the paper)"}
#: The family column: the model family and its paper.
DM_LRN_FAMILY = "DM-LRN (Senushkin et al.)"
PROMPT_DA_FAMILY = "PromptDA (Lin et al., CVPR 2025)"
PROMPT_DA_ENCODER = {"vits": "DINOv2 ViT-S/14", "vitl": "DINOv2 ViT-L/14"}
START, END = "<!-- model-table -->", "<!-- /model-table -->"
LICENCES_START, LICENCES_END = "<!-- weight-licences -->", "<!-- /weight-licences -->"
HEADER = ["| name | family | variant | encoder | parameters (M) | authors' code (M) | code licence | "
          "weights licence | trained weights |",
          "|---|---|---|---|---:|---:|---|---|---|"]


def dmzoo_licence() -> str:
    """dmzoo's own licence, from its package metadata."""
    meta = metadata("dmzoo")
    return meta.get("License-Expression") or meta["License"]


def tags_of(name: str) -> list[str]:
    """``name``'s pretrained tags, each marked with where it downloads from."""
    where = {**{t: " (hub)" for t in HUB_TAGS}, **{t: " (Drive)" for t in DRIVE_TAGS}}
    return [f"`{t}`{where.get(t, '')}" for t in dmzoo.list_models(f"{name}.*", pretrained=True)]


def licence_columns(name: str, model: torch.nn.Module) -> str:
    """The code licence, weights licence and trained-weights cells of ``name``'s row."""
    cls = type(model)
    code = getattr(cls, "code_licence", "") or dmzoo_licence()
    if isinstance(model, ComparisonNet):
        code = f"{dmzoo_licence()} (port of {code} code)"
    tags = tags_of(name)
    weights = (getattr(cls, "weights_licence", "") or "—") if tags else "—"
    return f"{code} | {weights} | {', '.join(tags) or '—'}"


def table() -> str:
    lines = list(HEADER)
    listed = set()
    for variant in VARIANTS:
        for b in range(5):
            name = f"{variant}_b{b}"
            model = dmzoo.create_model(name)
            count = sum(p.numel() for p in model.parameters()) / 1e6
            ref = AUTHORS.get(variant)
            lines.append(f"| `{name}` | {DM_LRN_FAMILY} | {DESCRIPTION[variant]} | EfficientNet-B{b} | {count:.3f} | "
                         f"{f'{ref[b]:.3f}' if ref else '—'} | {licence_columns(name, model)} |")
            listed.add(name)
    for variant in PROMPT_DA_VARIANTS:
        name = f"prompt_da_{variant}"
        with torch.device("meta"):  # counts the 340 M parameters of ViT-L without initialising them
            model = dmzoo.create_model(name)
        count = sum(p.numel() for p in model.parameters()) / 1e6
        lines.append(f"| `{name}` | {PROMPT_DA_FAMILY} | RGB + LiDAR depth prompt, DPT decoder with prompt "
                     f"fusion | {PROMPT_DA_ENCODER[variant]} | {count:.3f} | — | {licence_columns(name, model)} |")
        listed.add(name)
    for name in dmzoo.list_models():  # every other model (the comparison models), from its class attributes
        if name not in listed:
            lines.append(row(name))
    return "\n".join(lines)


def row(name: str) -> str:
    """The table row of a registered model: family and paper from its class attributes."""
    model = dmzoo.create_model(name)
    cls = type(model)
    count = sum(p.numel() for p in model.parameters()) / 1e6
    family = getattr(cls, "family", "") or cls.__name__
    official = getattr(cls, "official_parameters", 0)
    return (f"| `{name}` | {family} ({getattr(cls, 'paper', '') or '—'}) | {getattr(cls, 'summary', '') or '—'} | — | "
            f"{count:.3f} | {f'{official / 1e6:.3f}' if official else '—'} | {licence_columns(name, model)} |")


def weight_licences() -> str:
    """One line per licence of trained weights, with the tags released under it."""
    by_licence: dict[str, list[str]] = {}
    for tag, licence in dmzoo.list_models(pretrained=True, licences=True).items():
        by_licence.setdefault(licence, []).append(f"`{tag}`")
    return "\n".join(f"- {licence}: {', '.join(tags)}" for licence, tags in sorted(by_licence.items()))


def main() -> None:
    block_main(__doc__.splitlines()[0], {"model table": (START, END, table),
                                         "weights' licences": (LICENCES_START, LICENCES_END, weight_licences)})


if __name__ == "__main__":
    main()
