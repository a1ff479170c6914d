"""The ``bench`` subcommands, one module each.

Every module in :data:`COMMAND_MODULES` defines ``NAME`` (the subcommand), ``HELP`` (its
one-line help, also its description), ``add_arguments(parser)`` and ``run(args) -> int``
(the exit code); :func:`bench.cli.build_parser` lists them in this order. A module imports
what its command needs inside those functions, so that building the parser stays cheap.
"""
from __future__ import annotations

__all__ = ["COMMAND_MODULES", "format_optional"]

#: modules of this package, in the order of ``bench --help``
COMMAND_MODULES = ("inspect_data", "run", "train", "ship", "synth", "perf", "build_mini", "validate_judge",
                   "leaderboard", "check", "bootstrap", "fixture", "picture", "render", "report", "diagnose",
                   "experiment", "assets")


def format_optional(x, nd: int) -> str:
    """``x`` with ``nd`` decimals, or an empty cell for ``None``."""
    return "" if x is None else f"{x:.{nd}f}"
