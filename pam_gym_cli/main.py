"""The pam-gym command line: one subcommand per job, each a thin shell over a library function.

Every option is checked while the command line is parsed, before any work
starts: a value outside its range, or an output path that cannot be written
(a file where a folder is needed, a folder where a file is needed), is a
usage error (exit status 2), and so is a missing optional dependency that
the job would need (the line names the extra to install). Ctrl-C ends a job
with one line and exit status 130.

Status lines go to stderr (--quiet: warnings only; --verbose: debugging
lines too, each with its logger's name); results go to stdout.
"""

from __future__ import annotations

import argparse
import logging
import sys

from pam_gym.extras import missing
from pam_gym_cli.commands import COMMANDS
from pam_gym_cli.options import Version

__all__ = ["build_parser", "main", "configure_logging", "INTERRUPTED", "LOGGED_PACKAGES"]

#: Exit status after Ctrl-C: 128 + SIGINT, as a shell reports a job it interrupted.
INTERRUPTED = 130
#: The packages whose loggers the command line shows (each is silent on its own: a NullHandler).
LOGGED_PACKAGES = ("pam_gym", "controllers", "pam_experiment", "pam_gym_cli")


class _StderrHandler(logging.StreamHandler):
    """A handler writing to the ``sys.stderr`` of the moment (a redirected or captured stream)."""

    def __init__(self) -> None:
        logging.Handler.__init__(self)

    @property
    def stream(self):
        return sys.stderr


def configure_logging(verbosity: int) -> None:
    """Show the packages' log records on stderr: warnings only (``verbosity`` < 0), status lines (0),
    debugging lines with the logger's name (> 0). A second call replaces the first's handler."""
    level = logging.WARNING if verbosity < 0 else logging.INFO if verbosity == 0 else logging.DEBUG
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s" if verbosity > 0 else
                                           "%(message)s"))
    for name in LOGGED_PACKAGES:
        logger = logging.getLogger(name)
        for old in [h for h in logger.handlers if isinstance(h, _StderrHandler)]:
            logger.removeHandler(old)
        logger.addHandler(handler)
        logger.setLevel(level)


def _add_verbosity(parser: argparse.ArgumentParser, default) -> None:
    """-v/--verbose and -q/--quiet (before or after the subcommand's name)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-v", "--verbose", dest="verbosity", action="store_const", const=1, default=default,
                       help="also print debugging lines, each with the name of the module that logs it")
    group.add_argument("-q", "--quiet", dest="verbosity", action="store_const", const=-1, default=default,
                       help="print no status lines, only warnings, errors and the results")


def _missing_extra(args: argparse.Namespace) -> str | None:
    """The one line saying which extra the job needs and lacks, or None when it has what it needs."""
    for module, purpose, otherwise in args.needs(args):
        message = missing(module, purpose)
        if message is not None:
            return message + (f"; or {otherwise}" if otherwise else "")
    return None


def _interrupted(args: argparse.Namespace) -> str:
    """The one line that reports a Ctrl-C: with a checkpoint on disk, how to resume (a subcommand
    with its own kind of saved work says how through its ``resume_hint(args)``)."""
    hint = getattr(args, "resume_hint", None)
    text = hint(args) if hint is not None else None
    if text:
        return f"pam-gym {args.command}: interrupted; {text}"
    checkpoint = getattr(args, "checkpoint", None)
    if checkpoint is not None and checkpoint.is_file():
        return (f"pam-gym {args.command}: interrupted; {checkpoint} holds the last completed iteration: "
                "run the same command again to resume")
    return f"pam-gym {args.command}: interrupted"


def build_parser() -> argparse.ArgumentParser:
    """The parser of pam-gym and its subcommands (every option with its help and its checked type)."""
    parser = argparse.ArgumentParser(prog="pam-gym", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action=Version, help="print the version of pam-gym and exit")
    _add_verbosity(parser, default=0)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", help="the job to run")
    for command in COMMANDS:
        command_parser = command.add_parser(sub)
        _add_verbosity(command_parser, default=argparse.SUPPRESS)  # the top level's value unless given here
        command_parser.set_defaults(func=command.run, needs=getattr(command, "needs", lambda args: ()))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run pam-gym with ``argv`` (default: the process's arguments); the exit status."""
    args = build_parser().parse_args(argv)
    configure_logging(args.verbosity)
    absent = _missing_extra(args)
    if absent is not None:  # before any work: never a job that fails when its figures are due
        print(f"pam-gym {args.command}: error: {absent}", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(_interrupted(args), file=sys.stderr)
        return INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
