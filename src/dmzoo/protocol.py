"""The protocol card of a run: every setting behind a number, its value, where it comes from, its key.

A recipe's table starts with :func:`protocol_line` of its runs, and ``dmzoo recipe NAME
--protocol`` prints :func:`format_card` of each run without training. The card is read from the
run's resolved config (:func:`dmzoo.reproduce.resolve_config`), so it shows what will run, not
what was meant to. Each :class:`Setting` names its source: the paper's section, the authors'
released code (``SamsungLabs/saic_depth_completion``, the file), or dmzoo's own choice where the
two are silent.
"""
from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Setting", "format_card", "protocol_card", "protocol_line"]

_PAPER = "paper, Experimental setup, Implementation details"
_AUTHORS_TRAIN = "authors' tools/train_matterport.py"
#: DataModule class name -> (dataset label, its working size when the config gives none).
_DATASETS = {
    "MatterportDataModule": ("Matterport3D", "256x320"),
    "ScanNetDataModule": ("ScanNet", "480x640"),
    "NYUv2DataModule": ("NYUv2", "256x320"),
    "NYUv2RawDataModule": ("NYUv2 raw frames", "256x320"),
    "KittiDepthCompletionDataModule": ("KITTI depth completion", "352x1216"),
    "MotorcycleDataModule": ("the embedded Middlebury sample (smoke run)", "crops"),
    "RGBDFolderDataModule": ("an RGB-D folder", "as stored"),
}


@dataclass(frozen=True)
class Setting:
    """One line of a protocol card: ``name`` is ``value`` (from ``source``; changed with ``key``).

    ``short`` is the setting's phrase in a table's one-line protocol.
    """

    name: str
    value: str
    source: str
    key: str
    short: str


def _class_default(class_path: str | None, argument: str) -> Any:
    """The default of ``argument`` in the constructor of ``class_path`` (None if it has none)."""
    if not class_path:
        return None
    module, _, name = class_path.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        return None
    for klass in cls.__mro__:
        parameter = inspect.signature(klass.__init__).parameters.get(argument)
        if parameter is not None and parameter.default is not inspect.Parameter.empty:
            return parameter.default
    return None


def _argument(section: Mapping[str, Any], argument: str) -> Any:
    """``section.init_args[argument]``, else its class's default."""
    init_args = section.get("init_args") or {}
    return init_args[argument] if argument in init_args else _class_default(section.get("class_path"), argument)


def _callback(config: Mapping[str, Any], name: str) -> Mapping[str, Any] | None:
    for callback in (config.get("trainer") or {}).get("callbacks") or []:
        if isinstance(callback, Mapping) and str(callback.get("class_path", "")).endswith(name):
            return callback
    return None


def _describe_loss(loss: Any) -> str:
    if isinstance(loss, Mapping):
        return " + ".join(f"{weight if not isinstance(weight, Mapping) else weight.get('weight')} {name}"
                          for name, weight in loss.items())
    return str(loss)


def protocol_card(config: Mapping[str, Any]) -> list[Setting]:
    """The settings of the run that ``config`` (a resolved config mapping) describes."""
    trainer = config.get("trainer") or {}
    model, data = config.get("model") or {}, config.get("data") or {}
    data_class = str(data.get("class_path", "")).rpartition(".")[2]
    dataset, default_size = _DATASETS.get(data_class, (data_class or "?", "?"))
    size = _argument(data, "image_size") or _argument(data, "train_crop")
    size = "x".join(str(int(v)) for v in size) if size else default_size
    batch, accumulate = int(_argument(data, "batch_size")), int(trainer.get("accumulate_grad_batches") or 1)
    (split, split_short), (sync, sync_short) = _describe_split(config, batch, accumulate)
    lr, betas, decay = (_argument(model, k) for k in ("lr", "betas", "weight_decay"))
    from dmzoo.module import OPTIMIZERS

    optimizer = OPTIMIZERS[_argument(model, "optimizer") or "adam"].__name__
    reduction, align = _argument(model, "loss_reduction"), bool(_argument(model, "align_median"))
    monitor = (config.get("checkpoint") or {}).get("monitor")
    precision = trainer.get("precision")
    if precision is None:
        from dmzoo.precision import default_precision

        precision_value = ("dmzoo.precision.default_precision(): $DMZOO_PRECISION where set, else bf16-mixed "
                           "where the CPU or GPU computes bf16 natively, else 32-true; evaluated in float32")
        precision = default_precision()
    else:
        precision_value = str(precision)
    init = "model.init_args."
    name = str(_argument(model, "model"))
    comparison = _comparison_class(name)
    loss = _describe_loss(_argument(model, "loss"))
    official = comparison is not None and _argument(model, "loss") == comparison.official_loss
    training_source = f"{comparison.official_code}, its training (the paper: \"their official implementations\")" \
        if official else None
    start, start_short = _describe_start(_argument(model, "pretrained"), model, comparison)
    bn, bn_short = _describe_schedule(_callback(config, "BatchNormSchedule"))
    augmentation = _describe_augment(_argument(data, "augment"))
    input_value, input_short = _describe_input(data)
    total = batch * accumulate
    schedule, schedule_kwargs = _argument(model, "lr_schedule"), _argument(model, "lr_schedule_kwargs")
    from dmzoo.module import LR_SCHEDULES

    schedule_value = "constant" if schedule is None else \
        f"{LR_SCHEDULES[schedule][0].__name__} {dict(LR_SCHEDULES[schedule][1], **dict(schedule_kwargs or {}))}, per epoch"
    output_value, output_short, output_source = _describe_output(comparison, _argument(model, "model_kwargs") or {})
    return [
        Setting("data", f"{dataset}, {size}", "paper, Experimental setup, Datasets", "data.init_args.root",
                f"{dataset} {size}"),
        Setting("model", name, "paper, Table 1 and Appendix B" if comparison is None else
                f"{comparison.paper}; the function of {comparison.official_code}", init + "model", name),
        Setting("batch", split,
                training_source or ("authors' configs/*.yaml (train.batch_size: 32); the paper gives none" if total == 32
                                    else "dmzoo's choice (the authors' configs use 32; the paper gives none)"),
                "data.init_args.batch_size (global), trainer.accumulate_grad_batches, trainer.devices, "
                "trainer.num_nodes, global_batch.max_per_device", split_short),
        Setting("optimizer", f"{optimizer}, lr {lr:g}, betas {tuple(betas)}, weight decay {decay:g}",
                training_source or _PAPER, init + "lr", f"{optimizer} {lr:g}"),
        Setting("lr schedule", schedule_value, training_source or _PAPER, init + "lr_schedule",
                "constant lr" if schedule is None else f"{schedule} lr"),
        Setting("epochs", str(trainer.get("max_epochs")),
                training_source or f"{_PAPER} (100; {_AUTHORS_TRAIN} runs 200)",
                "trainer.max_epochs", f"{trainer.get('max_epochs')} epochs"),
        Setting("ImageNet start", start, "authors' utils/model_zoo.py (EfficientNet-PyTorch 1.0 release files)"
                if comparison is None else comparison.start_source, init + "pretrained", start_short),
        Setting("batch norm", bn, f"{_PAPER}; the released loop: authors' engine/train.py and engine/val.py",
                "trainer.callbacks: dmzoo.callbacks.BatchNormSchedule", bn_short),
        Setting("batch-norm statistics", sync, "dmzoo's choice: the statistics that one process of the global batch "
                "computes", "trainer.sync_batchnorm", sync_short),
        Setting("augmentation", augmentation, training_source or
                "paper, Results, KITTI (a flip); the paper and authors' train_matterport.py augment no indoor set",
                "data.init_args.augment", "no augmentation" if augmentation == "none" else augmentation),
        Setting("input", input_value, "paper, Approach, Training strategy",
                "data.init_args.input_mode, data.init_args.emulator", input_short),
        Setting("loss", loss, training_source or ("paper, Results, KITTI and Appendix A (Table 6)"
                                                  if data_class.startswith("Kitti") else "paper, Appendix A (Table 5)"),
                init + "loss", loss),
        Setting("loss reduction", "the official loss's own" if official else
                {"pixels": "mean over every valid pixel of the batch",
                 "image": "mean over the images of the batch"}.get(str(reduction), str(reduction)),
                training_source or "authors' metrics/absolute.py (every valid pixel)", init + "loss_reduction",
                "official reduction" if official else f"{reduction} reduction"),
        Setting("output", output_value, output_source, init + "model_kwargs", output_short),
        Setting("scale", "median log depth aligned to the sensor's" if align else "as predicted (no alignment)",
                "dmzoo's choice for scale-free losses (the paper is silent; the released models use log L1, "
                "no alignment)", init + "align_median", "median alignment" if align else "no alignment"),
        Setting("checkpoint", "last epoch" + (f"; best on validation ({monitor}) printed beside" if monitor else ""),
                "dmzoo's choice (the paper is silent; the authors kept the best by test MSE)",
                "checkpoint.monitor", "last epoch" + (" (+ best on validation)" if monitor else "")),
        Setting("precision", precision_value, "dmzoo's choice (the authors trained in fp32)", "trainer.precision",
                str(precision)),
        Setting("seed", str(config.get("seed_everything")), "dmzoo's choice", "seed_everything",
                f"seed {config.get('seed_everything')}"),
    ]


def _processes(config: Mapping[str, Any]) -> tuple[int | None, int]:
    """``(devices per node or None where "auto", nodes)`` of a config's trainer."""
    from dmzoo.distributed import count_devices

    trainer = config.get("trainer") or {}
    return count_devices(trainer.get("devices")), int(trainer.get("num_nodes") or 1)


def _plural(count: int, noun: str) -> str:
    return f"{count} {noun}" + ("s" if count != 1 else "")


def _describe_split(config: Mapping[str, Any], batch: int, accumulate: int
                    ) -> tuple[tuple[str, str], tuple[str, str]]:
    """(value, short) of the batch, the global batch and its split over devices x nodes
    (:class:`~dmzoo.distributed.GlobalBatch`), and of the batch-norm statistics (SyncBatchNorm or
    each device's own); raises :class:`~dmzoo.distributed.BatchSplitError` for a split that does not divide."""
    from dmzoo.distributed import split_global_batch

    trainer = config.get("trainer") or {}
    synced = bool(trainer.get("sync_batchnorm"))
    flag = f"trainer.sync_batchnorm: {str(synced).lower()}"
    total, (devices, nodes) = batch * accumulate, _processes(config)
    limit = (config.get("global_batch") or {}).get("max_per_device") or batch
    whole, per_device = "batch norm of the global batch", "batch norm per device"
    if devices is None:
        return ((f"global {total}, split at launch over the devices found (trainer.devices: auto) x "
                 f"{_plural(nodes, 'node')}, at most {limit} per device", f"batch {total}"),
                (f"synchronised ({flag}): each forward's images of every process together", whole) if synced
                else (f"per device ({flag}): each device's own images", per_device))
    share, accumulation = split_global_batch(total, devices, nodes, limit)
    processes = devices * nodes
    batch_setting = (f"global {total} = {share} per device x {_plural(devices, 'device')} x {_plural(nodes, 'node')}"
                     + (f" x {accumulation} accumulated" if accumulation > 1 else ""), f"batch {total}")
    if processes == 1:
        return batch_setting, (f"one process: each forward's {share} images ({flag}, for several)", whole)
    if synced:
        return batch_setting, (f"synchronised ({flag}): each forward's {share * processes} images over the "
                               f"{processes} processes", whole)
    return batch_setting, (f"per device ({flag}): each device's own {share} images", per_device)


def _comparison_class(name: str) -> type | None:
    """The :class:`~dmzoo.models.comparison.ComparisonNet` class of a model name or tag, else None."""
    from dmzoo.models.comparison import MODEL_CLASSES

    return MODEL_CLASSES.get(name.partition(".")[0])


def _describe_output(comparison: type | None, kwargs: Mapping[str, Any]) -> tuple[str, str, str]:
    """(value, short phrase, source) of the output setting: log depth, or a comparison model's clamp."""
    if comparison is None:
        return "log depth, the network's own output", "log depth out", "paper, Approach"
    from dmzoo.models.comparison import DEFAULT_MIN_DEPTH

    low, high = kwargs.get("min_depth", DEFAULT_MIN_DEPTH), kwargs.get("max_depth")
    cap = f"[{low:g}, {high:g}] m" if high is not None else f"[{low:g} m, no cap]"
    return (f"the official {comparison.main_output!r} output in metres, clamped to {cap}, then its log "
            "(straight-through gradient); the whole frame, no KITTI crop or depth cap",
            f"clamp {cap}", "dmzoo's choice: the paper does not say how the KITTI crop, depth cap and output clamp "
            "were adapted indoors (Van Gansbeke et al.'s KITTI test clamps to [0, 85] m)")


def _describe_start(pretrained: Any, model: Mapping[str, Any], comparison: type | None = None) -> tuple[str, str]:
    kwargs = _argument(model, "model_kwargs") or {}
    if comparison is not None:
        if isinstance(pretrained, str) and pretrained:
            return f"{comparison.start_name} from {pretrained}", f"{comparison.start_name} from {pretrained}"
        return "none: random initialisation", "random start"
    if pretrained is True:
        if (kwargs.get("build") or "authors") == "authors" and "encoder_family" not in kwargs:
            return ("ImageNet: the authors' start, EfficientNet-PyTorch 1.0 release files (pretrained=True)",
                    "authors' ImageNet start")
        return "ImageNet: timm's weights of the timm build (pretrained=True)", "timm's ImageNet start"
    if not pretrained:
        return "none: random initialisation", "random start"
    return f"ImageNet weights from {pretrained}", f"ImageNet start from {pretrained}"


def _describe_schedule(callback: Mapping[str, Any] | None) -> tuple[str, str]:
    if callback is None:
        return "trains throughout (no BatchNormSchedule)", "batch norm trains throughout"
    epochs, mode = _argument(callback, "finetune_epochs"), _argument(callback, "mode")
    span = "the first epoch" if epochs == 1 else f"the first {epochs} epochs"
    if mode == "authors":
        return (f"trains in {span}; then the network runs in eval mode: running statistics, affine weights "
                "train, drop-connect off (mode: authors)", f"network in eval mode after {span} (authors)")
    return (f"trains in {span}; then statistics and affine weights fixed, drop-connect on (mode: paper)",
            f"batch norm fixed after {span} (paper)")


def _describe_augment(augment: Any) -> str:
    """``none``, or the parts of an augmentation config that act (flip, rotation, colour jitter)."""
    if augment is None or augment is False:
        return "none"
    from dmzoo.data.augment import AugmentationConfig

    config = (AugmentationConfig() if augment is True else AugmentationConfig(**augment)
              if isinstance(augment, Mapping) else augment)
    parts = [f"horizontal flip p={config.hflip_p:g}"] if config.hflip_p else []
    if config.rotate_deg and config.rotate_p:
        parts.append(f"rotation up to {config.rotate_deg:g} deg p={config.rotate_p:g}")
    if config.has_color:
        parts.append(f"colour jitter p={config.color_p:g}")
    return ", ".join(parts) or "none"


def _describe_input(data: Mapping[str, Any]) -> tuple[str, str]:
    mode = _argument(data, "input_mode")
    if mode in (None, "sensor"):
        return "real sensor depth in, ground truth as target", "sensor depth in"
    emulator = _argument(data, "emulator")
    kwargs = _argument(data, "emulator_kwargs") or {}
    extra = f" {dict(kwargs)}" if kwargs else ""
    evaluation = _argument(data, "eval_input_mode")
    tested = f"; evaluation: {evaluation}" if evaluation and evaluation != mode else ""
    return f"{mode}: the {emulator} emulator{extra}{tested}", f"{emulator} emulation"


def protocol_line(cards: Mapping[str, Sequence[Setting]]) -> str:
    """``protocol: ...`` over runs: the settings they share, then a ``per run`` line for each that differs."""
    names = [s.name for s in next(iter(cards.values()))]
    values = {name: [next(s.short for s in card if s.name == name) for card in cards.values()] for name in names}
    line = "protocol: " + ", ".join(vals[0] for vals in values.values() if len(set(vals)) == 1)
    for name, vals in values.items():
        if len(set(vals)) > 1:
            line += f"\nper run, {name}: " + "; ".join(f"{run}: {value}" for run, value in zip(cards, vals))
    return line


def format_card(cards: Mapping[str, Sequence[Setting]]) -> str:
    """One Markdown table for the runs of a recipe: setting, value, source, config key.

    A setting whose value differs between runs lists each run's value.
    """
    first = next(iter(cards.values()))
    lines = [f"Runs: {', '.join(cards)}" + ("" if list(cards)[-1].endswith(".") else "."), "", "| setting | value | source | config key |", "|---|---|---|---|"]
    for index, setting in enumerate(first):
        values = [card[index].value for card in cards.values()]
        value = values[0] if len(set(values)) == 1 else "; ".join(f"{run}: {v}" for run, v in zip(cards, values))
        sources = list(dict.fromkeys(card[index].source for card in cards.values()))
        lines.append(f"| {setting.name} | {value} | {'; '.join(sources)} | `{setting.key}` |")
    return "\n".join(lines) + "\n"
