"""The pam-gym command line: one subcommand per job, each a thin shell over a library function.

Every option is checked while the command line is parsed, before any work
starts: a value outside its range, or an output path that cannot be written
(a file where a folder is needed, a folder where a file is needed), is a
usage error (exit status 2). Ctrl-C ends a job with one line and exit
status 130.
"""

from __future__ import annotations

import argparse
import sys

from pam_gym_cli.commands import COMMANDS
from pam_gym_cli.options import Version

__all__ = ["build_parser", "main", "INTERRUPTED"]

#: Exit status after Ctrl-C: 128 + SIGINT, as a shell reports a job it interrupted.
INTERRUPTED = 130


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
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", help="the job to run")
    for command in COMMANDS:
        command.add_parser(sub).set_defaults(func=command.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run pam-gym with ``argv`` (default: the process's arguments); the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(_interrupted(args), file=sys.stderr)
        return INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
