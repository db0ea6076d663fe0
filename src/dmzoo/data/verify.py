"""``dmzoo verify-data <dataset> <root>``: check a dataset root before anyone trains on it.

It indexes every split the DataModule would serve (with the same options), reads every frame
(or the first ``--limit``), and prints: frame counts per split, missing and unreadable files,
size mismatches, depth value ranges in metres, and the first problems with their paths. A frame
without any valid depth, or whose median depth lies outside the DataModule's ``depth_range`` (a
wrong unit, e.g. millimetres read as metres), is a problem, as it would stop training; a typical
depth unusual for the dataset kind is a warning. Last it says what the root can be used for:
predict (how many frames), fit (how many training and validation frames) and test; an empty
split is no problem of a file, it only rules out the uses that need it (a one-frame capture
predicts, but cannot fit).
Exit status: 0 = no problems and at least one use, 1 = problems found or no use, 2 = bad arguments or root.
"""
from __future__ import annotations

import argparse
import ast
import inspect
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np
from torch.utils.data import DataLoader, Dataset

from dmzoo.data.datamodule import DepthDataModule
from dmzoo.data.io import DataError, check_depth_plausible
from dmzoo.data.layouts import LAYOUTS, CaptureSource
from dmzoo.data.registry import get_datamodule, list_datamodules
from dmzoo.data.sources import FrameSource, Problem
PLAUSIBLE_MEDIAN_M = {"indoor": (0.1, 20.0), "kitti": (1.0, 100.0)}
"""Range of a frame-median depth in metres outside which the unit is probably wrong."""


@dataclass
class FrameCheck:
    """What reading one frame found: an error, or its size and per-map depth statistics."""

    name: str
    error: str | None = None
    shape: tuple[int, int] | None = None
    stats: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    """map -> (min, median, max of valid depth in metres, valid fraction)."""


@dataclass
class SplitReport:
    """Counts, problems and depth ranges of one split."""

    split: str
    indexed: int = 0
    """Frames found with all their files (frames with missing files are problems instead)."""
    checked: int = 0
    readable: int = 0
    problems: list[Problem] = field(default_factory=list)
    frames: list[FrameCheck] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _depth_stats(depth: np.ndarray) -> tuple[float, float, float, float]:
    valid = depth[depth > 0]
    if valid.size == 0:
        return (0.0, 0.0, 0.0, 0.0)
    return (float(valid.min()), float(np.median(valid)), float(valid.max()), valid.size / depth.size)


class _FrameChecker(Dataset):
    """Reads frames of a source and reports instead of raising (so workers can do the reading)."""

    def __init__(self, source: FrameSource, count: int, depth_range: tuple[float, float] | None) -> None:
        self.source = source
        self.count = count
        self.depth_range = depth_range

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, index: int) -> FrameCheck:
        name = self.source.name(index)
        try:
            sample = self.source.load(index)
        except (DataError, OSError) as error:
            return FrameCheck(name=name, error=str(error))
        check = FrameCheck(name=name, shape=tuple(sample.rgb.shape[:2]))  # type: ignore[arg-type]
        for key, depth in (("sensor", sample.sensor), ("gt", sample.gt)):
            if depth is not None:
                check.stats[key] = _depth_stats(depth)
                try:
                    check_depth_plausible(depth, f"{sample.key} ({key})", self.depth_range)
                except DataError as error:
                    check.error = check.error or str(error)
        return check


def _as_list(batch: list[FrameCheck]) -> list[FrameCheck]:
    return batch


def check_split(datamodule: DepthDataModule, split: str, *, limit: int | None = None,
                workers: int = 0) -> SplitReport:
    """Index and read one split, collecting problems instead of stopping at the first."""
    report = SplitReport(split)
    try:
        discovery = datamodule.discover(split)  # type: ignore[arg-type]
    except (DataError, OSError) as error:
        report.problems.append(Problem("", str(error)))
        return report
    report.problems.extend(discovery.problems)
    source = discovery.source
    report.indexed = len(source)
    report.checked = len(source) if limit is None else min(limit, len(source))
    if len(source) == 0:
        return report
    loader = DataLoader(_FrameChecker(source, report.checked, datamodule.depth_range), batch_size=8, num_workers=workers,
                        collate_fn=_as_list)
    for batch in loader:
        for check in batch:
            report.frames.append(check)
            if check.shape is not None:
                report.readable += 1
            if check.error is not None:
                report.problems.append(Problem("", check.error))
    low, high = PLAUSIBLE_MEDIAN_M[datamodule.metric_kind]
    for key in ("sensor", "gt"):
        medians = [c.stats[key][1] for c in report.frames if key in c.stats and c.stats[key][3] > 0]
        if medians:
            typical = float(np.median(medians))
            if not low <= typical <= high:
                report.warnings.append(f"{split}: typical {key} depth is {typical:.4g} m, outside the plausible "
                                       f"{low:g}-{high:g} m; check the depth scale (units per metre)")
    return report


def _range_rows(report: SplitReport) -> list[str]:
    rows = []
    for key in ("sensor", "gt"):
        stats = [c.stats[key] for c in report.frames if key in c.stats]
        if not stats:
            continue
        valid = [s for s in stats if s[3] > 0]
        if valid:
            low, high = min(s[0] for s in valid), max(s[2] for s in valid)
            median = float(np.median([s[1] for s in valid]))
        else:
            low = high = median = 0.0
        coverage = 100.0 * float(np.mean([s[3] for s in stats]))
        rows.append(f"  {report.split:<8} {key:<7} {low:>9.3f} {median:>9.3f} {high:>9.3f} {coverage:>8.1f}%")
    return rows


def _good_frames(report: SplitReport | None) -> list[str]:
    """Names of the checked frames of a split that read and passed the depth checks."""
    return [] if report is None else [check.name for check in report.frames if check.error is None]


def _split_use(reports: dict[str, SplitReport], splits: Sequence[str], what: Sequence[str]) -> tuple[bool, str]:
    """Whether the ``splits`` (named ``what`` in the text) serve a use, and the line that says so."""
    counts = [len(_good_frames(reports.get(split))) for split in splits]
    empty = [f"the {split} split has no usable frames" for split, count in zip(splits, counts) if count == 0]
    found = " and ".join(f"{count} {name} frame{'s' * (count != 1)}" for count, name in zip(counts, what))
    if empty:
        total = len({name for report in reports.values() for name in _good_frames(report)})
        hint = (f" ({total} usable frame{'s' * (total != 1)} in all; it needs one for each split, so record or "
                "add frames, or set -o val_fraction=...)" if total else "")
        return False, f"no: {' and '.join(empty)}{hint}"
    if any(reports[split].problems for split in splits):
        return False, f"not until the problems below are fixed ({found} read well)"
    return True, f"yes: {found}"


def usage(reports: Sequence[SplitReport], *, all_frames_predict: bool) -> list[tuple[str, bool, str]]:
    """(use, possible, why) for predict, fit and test.

    ``all_frames_predict``: ``dmzoo complete`` reads every frame of the root (folders and
    capture layouts), so predict counts the usable frames of all splits; else the predict split
    (or the test split) of ``dmzoo predict --config``.
    """
    by_split = {report.split: report for report in reports}
    uses = []
    if all_frames_predict:
        count = len({name for report in reports for name in _good_frames(report)})
        uses.append(("predict", count > 0, f"yes: {count} frame{'s' * (count != 1)} (dmzoo complete)"
                     if count else "no: no frame reads well"))
    else:
        split = "predict" if "predict" in by_split else "test"
        uses.append(("predict", *_split_use(by_split, [split], [f"{split}-split"])))
    uses.append(("fit", *_split_use(by_split, ["train", "val"], ["training", "validation"])))
    if "test" in by_split:
        uses.append(("test", *_split_use(by_split, ["test"], ["test"])))
    return uses


def print_report(reports: Sequence[SplitReport], *, dataset: str, root: str, max_problems: int,
                 out: TextIO, all_frames_predict: bool = False) -> bool:
    """Print the report; returns True when the root has no problems and at least one use."""
    print(f"dmzoo verify-data: {dataset} at {root}", file=out)
    print(f"  {'split':<8} {'frames':>8} {'checked':>8} {'readable':>9} {'problems':>9}", file=out)
    for report in reports:
        print(f"  {report.split:<8} {report.indexed:>8} {report.checked:>8} {report.readable:>9} "
              f"{len(report.problems):>9}", file=out)
    range_rows = [row for report in reports for row in _range_rows(report)]
    if range_rows:
        print("depth of valid pixels, metres (min / median of frame medians / max, mean valid share):", file=out)
        print(f"  {'split':<8} {'map':<7} {'min':>9} {'median':>9} {'max':>9} {'valid':>9}", file=out)
        for row in range_rows:
            print(row, file=out)
    sizes = sorted({c.shape for report in reports for c in report.frames if c.shape is not None})
    if sizes:
        print("frame sizes (H x W) after loading: " + ", ".join(f"{h}x{w}" for h, w in sizes), file=out)
    warnings = [w for report in reports for w in report.warnings]
    for warning in warnings:
        print(f"warning: {warning}", file=out)
    uses = usage(reports, all_frames_predict=all_frames_predict)
    print("can be used for:", file=out)
    for use, _, why in uses:
        print(f"  {use:<8} {why}", file=out)
    problems = [p for report in reports for p in report.problems]
    if problems:
        shown = problems[:max_problems]
        print(f"problems (first {len(shown)} of {len(problems)}):", file=out)
        for problem in shown:
            print(f"  {problem}", file=out)
        print(f"NOT USABLE: {len(problems)} problem(s); fix or remove the files above and run again.", file=out)
        return False
    possible = [use for use, ok, _ in uses if ok]
    if not possible:
        print("NOT USABLE: no frame to predict, fit or test on.", file=out)
        return False
    if len(possible) == len(uses):
        print("usable: no problems found.", file=out)
    else:
        ruled_out = ", ".join(use for use, ok, _ in uses if not ok)
        print(f"usable for {', '.join(possible)} (not {ruled_out}): no problems found.", file=out)
    return True


def parse_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` -> (key, value); VALUE is a Python literal when it parses as one, else a string."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"option {text!r} must look like KEY=VALUE, e.g. depth_scale=1000")
    try:
        parsed: Any = ast.literal_eval(value)
    except (ValueError, SyntaxError):
        parsed = value
    return key.strip(), parsed


def _init_arguments(cls: type, base: type) -> list[str]:
    """The keyword arguments of ``cls(...)``, gathered along its classes down to ``base``."""
    names: list[str] = []
    for klass in cls.__mro__:
        if not (isinstance(klass, type) and issubclass(klass, base)):
            continue
        for parameter in inspect.signature(klass.__init__).parameters.values():
            if parameter.kind in (parameter.POSITIONAL_OR_KEYWORD, parameter.KEYWORD_ONLY) \
                    and parameter.name not in ("self", "root", *names):
                names.append(parameter.name)
    return names


def route_options(options: dict[str, Any], datamodule: type[DepthDataModule],
                  layout: str | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """Sort ``-o KEY=VALUE`` options by name: (DataModule arguments, capture layout options).

    A name the DataModule takes goes to it (``stride``, ``grid``, ... it passes on to the layout
    itself); a name only the layout ``layout`` takes (``camera``, ``intrinsics_file``,
    ``max_pixels``, ...) goes to the layout. Any other name is an error listing both sets.
    """
    module_names = _init_arguments(datamodule, DepthDataModule)
    layout_names = [] if layout is None else [name for name in _init_arguments(LAYOUTS[layout], CaptureSource)
                                              if name not in module_names]
    unknown = [key for key in options if key not in module_names and key not in layout_names]
    if unknown:
        layout_text = f"; options of the {layout!r} layout: {', '.join(layout_names)}" if layout else ""
        raise ValueError(f"unknown option(s) {', '.join(map(repr, unknown))}: -o takes an argument of "
                         f"{datamodule.__name__} ({', '.join(module_names)}){layout_text}")
    return ({key: value for key, value in options.items() if key in module_names},
            {key: value for key, value in options.items() if key in layout_names})


PREDICT_READER_SETTINGS = ("stride", "confidence_threshold", "grid", "depth_scale", "depth_range")
"""The DataModule arguments ``dmzoo complete`` reads frames with (its options of the same names)."""


def predict_options(texts: Sequence[str], layout: str, command: str = "dmzoo complete"
                    ) -> tuple[dict[str, Any], dict[str, Any]]:
    """``command``'s ``-o`` options (``dmzoo complete``, ``dmzoo stream``), with the meaning they have in
    ``verify-data`` and configs: (reader settings of :data:`PREDICT_READER_SETTINGS`, capture layout options)."""
    from dmzoo.data.folder import RGBDFolderDataModule

    settings, layout_options = route_options(dict(parse_option(text) for text in texts), RGBDFolderDataModule,
                                             None if layout == "folder" else layout)
    unused = [key for key in settings if key not in PREDICT_READER_SETTINGS]
    if unused:
        raise ValueError(f"option(s) {', '.join(map(repr, unused))} of RGBDFolderDataModule do nothing in "
                         f"{command}, which reads frames with {', '.join(PREDICT_READER_SETTINGS)} and the "
                         "layout's own options")
    return settings, layout_options


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dmzoo verify-data", description=__doc__.splitlines()[0])
    parser.add_argument("dataset", choices=sorted([*list_datamodules(), *LAYOUTS]),
                        help="which dataset layout to expect; a capture layout name (tum, stray, ...) "
                             "means the folder DataModule with that layout")
    parser.add_argument("root", help="the dataset root folder")
    parser.add_argument("-o", "--option", action="append", default=[], metavar="KEY=VALUE",
                        help="a DataModule argument or a capture layout option, by name, e.g. "
                             "-o raw_root=/data/kitti_raw -o depth_scale=1000 -o camera=freiburg2")
    parser.add_argument("--limit", type=int, default=None, help="read at most N frames per split")
    parser.add_argument("--max-problems", type=int, default=10, help="how many problems to list (default 10)")
    parser.add_argument("--workers", type=int, default=0, help="reader processes (default 0: this process)")
    return parser


def main(argv: list[str] | None = None, out: TextIO | None = None) -> int:
    """Entry point of ``dmzoo verify-data``; returns the exit status (0 = usable)."""
    out = out or sys.stdout
    args = build_parser().parse_args(argv)
    try:
        options = dict(parse_option(text) for text in args.option)
        if args.dataset in LAYOUTS:
            options["layout"] = args.dataset
        cls = get_datamodule("folder" if args.dataset in LAYOUTS else args.dataset)
        layout = options.get("layout") if args.dataset in (*LAYOUTS, "folder") else None
        options, layout_options = route_options(options, cls, layout if layout in LAYOUTS else None)
        if layout_options:
            options["layout_options"] = {**(options.get("layout_options") or {}), **layout_options}
        datamodule = cls(args.root, **options) if cls.needs_root else cls(**options)
    except (ValueError, TypeError) as error:
        print(f"error: {error}", file=out)
        return 2
    if args.limit is not None and args.limit < 1:
        print("error: --limit must be >= 1", file=out)
        return 2
    reports = [check_split(datamodule, split, limit=args.limit, workers=args.workers)
               for split in datamodule.splits]
    usable = print_report(reports, dataset=args.dataset, root=args.root, max_problems=args.max_problems, out=out,
                          all_frames_predict=args.dataset in (*LAYOUTS, "folder"))
    return 0 if usable else 1


if __name__ == "__main__":
    raise SystemExit(main())
