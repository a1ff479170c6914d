"""``bench``: the command-line entry point of dgtr-bench.

Each subcommand is a module of :mod:`bench.commands` (listed in
:data:`bench.commands.COMMAND_MODULES`) with ``NAME``, ``HELP``, ``add_arguments(parser)``
and ``run(args) -> int``; this module builds the parser from them and turns errors into
one line and an exit code (:data:`EXIT_CODES_HELP`).
"""
from __future__ import annotations

import argparse
import importlib
import sys

from bench.commands import COMMAND_MODULES

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``bench run: error: ... (see bench run --help)``), exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    debug_help = "on an error, show the full Python traceback instead of one line"
    common = argparse.ArgumentParser(add_help=False)  # --debug after the subcommand too
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=debug_help)
    parser = _Parser(
        prog="bench",
        description="dgtr-bench: physics-validated benchmark for dexterous grasp generation "
                    "(DGTR, baselines, MuJoCo judge).",
        epilog=EXIT_CODES_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--debug", action="store_true", help=debug_help)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for module_name in COMMAND_MODULES:
        command = importlib.import_module(f"bench.commands.{module_name}")
        p = sub.add_parser(command.NAME, help=command.HELP, description=command.HELP, parents=[common],
                           epilog=EXIT_CODES_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
        command.add_arguments(p)
        p.set_defaults(_run=command.run)
    return parser


EXIT_CODES_HELP = """exit codes:
  0    success
  1    bad data or a failed run: a file, dataset, mesh, checkpoint, method output or run
       folder that cannot be used, an operating-system error (missing file, permission
       denied, disk full), or a regression found by `bench check`
  2    bad usage: an unknown option, a value out of range, an --out folder that holds
       another command's run
  3    internal error (a bug: please report it with the --debug traceback)
  130  interrupted (Ctrl-C); `bench run` resumes when the same command is rerun
errors are one line on stderr; --debug shows the traceback"""


def _os_error_line(e: OSError) -> str:
    where = " -> ".join(str(f) for f in (e.filename, e.filename2) if f is not None)
    what = e.strerror or str(e) or type(e).__name__
    return f"{where}: {what}" if where else what


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; returns the exit code (see :data:`EXIT_CODES_HELP`)."""
    from dgtr.errors import EXIT_DATA, EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_USAGE, BenchError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_USAGE
    prefix = f"bench {args.command}"
    try:
        return args._run(args)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"{prefix}: interrupted" + (f"; {getattr(args, '_resume_hint')}" if getattr(args, "_resume_hint", None)
                                          else ""), file=sys.stderr)
        return EXIT_INTERRUPTED
    except BenchError as e:
        if args.debug:
            raise
        print(f"{prefix}: error: {e}", file=sys.stderr)
        return e.exit_code
    except OSError as e:
        if args.debug:
            raise
        print(f"{prefix}: error: {_os_error_line(e)}", file=sys.stderr)
        return EXIT_DATA
    except (ValueError, KeyError, TypeError, ImportError) as e:
        # library checks that predate dgtr.errors: still one line, as bad data
        if args.debug:
            raise
        msg = " ".join((e.args[0] if isinstance(e, KeyError) and e.args else str(e)).__str__().split())
        print(f"{prefix}: error: {msg or type(e).__name__}", file=sys.stderr)
        return EXIT_DATA
    except Exception as e:  # a bug: say so in one line, keep the traceback for --debug
        if args.debug:
            raise
        print(f"{prefix}: internal error: {type(e).__name__}: {' '.join(str(e).split())} "
              "(rerun with --debug for the traceback, and please report it)", file=sys.stderr)
        return EXIT_INTERNAL
