"""What several commands share: ``--model REF`` and how it runs, capture reading, the Rerun viewer,
and the one-line error of a command that cannot go on."""
from __future__ import annotations

import argparse
import sys
from typing import Any

#: What a command reports in one line (exit status 2) instead of a traceback: a model reference
#: that does not load (a missing file, an unknown name, a tag that cannot be downloaded, a missing
#: extra) and bad inputs.
COMMAND_ERRORS = (ValueError, OSError, ImportError, RuntimeError)


def add_model_argument(parser: argparse.ArgumentParser, graphs: bool = True) -> None:
    """``--model REF`` (``--checkpoint REF`` is the same option): the model a command runs or writes."""
    graph = " or an exported .onnx graph" if graphs else ""
    parser.add_argument("--model", "--checkpoint", dest="model", metavar="REF", required=True,
                        help=f"the model: a registered name (dmzoo models), a pretrained tag (dmzoo models "
                             f"--pretrained; downloaded once into the torch hub cache), a .ckpt file (dmzoo fit, "
                             f"dmzoo convert){graph}")


def add_session_arguments(parser: argparse.ArgumentParser) -> None:
    """``--model REF`` and how it runs: ``--runtime``, ``--device``, ``--align-median`` (:func:`session_model`)."""
    from dmzoo.runtimes import RUNTIMES

    add_model_argument(parser)
    parser.add_argument("--runtime", choices=("auto", *RUNTIMES), default=None,
                        help="what runs the model: auto (default; $DMZOO_RUNTIME replaces it) runs a .ckpt file "
                             "as its exported graph, cached beside it, on the fastest runtime installed on the "
                             "CPU, and a name or tag on PyTorch (see dmzoo.runtimes)")
    parser.add_argument("--device", default=None, help="e.g. cpu or cuda (default: cpu)")
    parser.add_argument("--align-median", action=argparse.BooleanOptionalAction, default=None,
                        help="median-align to the sensor (default: the model's setting)")


def session_model(reference: str) -> Any:
    """``--model REF`` resolved before any input is read, so a model that does not load is the first
    error: a file stays its path (a session caches a checkpoint's export beside it), a name or a
    tag is loaded (:func:`dmzoo.reference.load_system`)."""
    from dmzoo.reference import load_system, parse_reference

    parsed = parse_reference(reference)
    return reference if parsed.kind in ("checkpoint", "graph") else load_system(parsed)


def add_capture_arguments(parser: argparse.ArgumentParser) -> None:
    """``-o KEY=VALUE`` layout options and reading settings, and the input depth-range check."""
    from dmzoo.data.io import PLAUSIBLE_DEPTH_M

    parser.add_argument("-o", "--option", "--layout-option", dest="option", action="append", default=[],
                        metavar="KEY=VALUE", help="a capture layout option or a reading setting, by name as in "
                                                  "verify-data, e.g. -o camera=freiburg2")
    parser.add_argument("--depth-range", type=float, nargs=2, metavar=("LOW", "HIGH"), default=PLAUSIBLE_DEPTH_M,
                        help="metres the median input depth of a frame must lie in (default: %(default)s)")
    parser.add_argument("--no-depth-range", dest="depth_range", action="store_const", const=None,
                        help="do not check the input depth units")


def add_rerun_argument(parser: argparse.ArgumentParser) -> None:
    """``--rerun [FILE.rrd]`` (:func:`open_viewer`)."""
    parser.add_argument("--rerun", nargs="?", const="", metavar="FILE.rrd",
                        help="also log every completed frame to a Rerun recording FILE.rrd (open it with `rerun "
                             "FILE.rrd`), or without FILE to a Rerun Viewer it starts; needs pip install "
                             "'dmzoo[viewer]'; see dmzoo.viewer")


def open_viewer(target: str | None) -> Any:
    """What ``--rerun [FILE.rrd]`` asks for: nothing (None), a recording into FILE.rrd, or (no FILE) a Rerun Viewer."""
    if target is None:
        return None
    from dmzoo.viewer import RerunLog

    return RerunLog(target or None)


def report_error(command: str, error: BaseException) -> int:
    """Print the first line of ``error`` as ``dmzoo COMMAND: error: ...`` on stderr; returns the exit status, 2."""
    lines = str(error).strip().splitlines()
    print(f"dmzoo {command}: error: {lines[0] if lines else type(error).__name__}", file=sys.stderr)
    return 2
