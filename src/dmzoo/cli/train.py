"""``dmzoo fit | validate | test | predict``: LightningCLI on a config (:class:`dmzoo.lightning_cli.DmzooCLI`).

``--verbose`` anywhere on the command line also prints Lightning's accelerator banner and tips.
"""
from __future__ import annotations

import sys
from collections.abc import Sequence

#: What ``dmzoo predict --input`` prints before it runs ``dmzoo complete``.
PREDICT_INPUT_DEPRECATED = ("dmzoo predict: warning: `dmzoo predict --input` is deprecated and will be removed in "
                            "the next release; use `dmzoo complete` (same options)")


def fit(argv: Sequence[str]) -> int:
    """``dmzoo fit``: train on a config."""
    return run_lightning("fit", argv)


def validate(argv: Sequence[str]) -> int:
    """``dmzoo validate``: evaluate on a config's validation split."""
    return run_lightning("validate", argv)


def test(argv: Sequence[str]) -> int:
    """``dmzoo test``: evaluate on a config's test split."""
    return run_lightning("test", argv)


def predict(argv: Sequence[str]) -> int:
    """``dmzoo predict``: Lightning's predict on a config's DataModule; with ``--input``, ``dmzoo
    complete`` after a deprecation notice on stderr."""
    if any(arg == "--input" or arg.startswith("--input=") for arg in argv):
        from dmzoo.cli import complete

        print(PREDICT_INPUT_DEPRECATED, file=sys.stderr)
        return complete.main(argv)
    return run_lightning("predict", argv)


def run_lightning(subcommand: str, argv: Sequence[str]) -> int:
    """Run ``DmzooCLI`` on ``subcommand`` and ``argv``; returns the exit status (2: an error the user
    can fix, printed as one ``dmzoo SUBCOMMAND: error: ...`` message)."""
    from dmzoo.cli.options import report_error
    from dmzoo.lightning_cli import DmzooCLI, user_error

    verbose = "--verbose" in argv
    try:
        DmzooCLI(args=[subcommand, *(arg for arg in argv if arg != "--verbose")], verbose=verbose)
    except Exception as error:
        cause = user_error(error)
        if cause is None:
            raise
        return report_error(subcommand, cause)
    return 0
