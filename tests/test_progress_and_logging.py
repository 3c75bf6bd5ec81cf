"""The progress bar behind the library's ``progress`` hooks, the packages' logging and the command line's
--verbose / --quiet, and the plain text of every ``--help``."""

from __future__ import annotations

import argparse
import io
import logging
import re

import pytest

from pam_gym.progress import ProgressBar
from pam_gym_cli.main import LOGGED_PACKAGES, build_parser, configure_logging, main


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def test_the_bar_draws_on_a_terminal_only():
    shown, piped = Terminal(), io.StringIO()
    for stream in (shown, piped):
        bar = ProgressBar("sweep", unit="job", stream=stream)
        for done in range(1, 9):
            bar(done, 8, status=f"{done} finished")
    assert piped.getvalue() == ""
    last = shown.getvalue().split("\r")[-1]
    assert last.startswith("sweep: 100%") and "8/8" in last and "job" in last and "8 finished" in last
    assert last.endswith("\n")  # reaching the total closes the bar's line


def test_pso_draws_its_iterations_and_best_cost():
    from controllers.tuning import SwarmProgress, minimize

    shown = Terminal()
    result = minimize(lambda x: (x ** 2).sum(axis=1), [-1.0], [1.0], iterations=25, seed=0,
                      callback=SwarmProgress(stream=shown))
    last = shown.getvalue().split("\r")[-1]
    assert "25/25" in last and f"best {result.cost:.4e}" in last and "evals/s" in last


@pytest.fixture
def cli_logging():
    """Leave the packages' loggers as the command line found them."""
    saved = {name: (logging.getLogger(name).level, list(logging.getLogger(name).handlers)) for name in LOGGED_PACKAGES}
    yield
    for name, (level, handlers) in saved.items():
        logger = logging.getLogger(name)
        logger.setLevel(level)
        logger.handlers[:] = handlers


def test_the_library_is_silent_until_the_application_configures_logging():
    import importlib

    for name in ("pam_gym", "controllers", "pam_experiment"):
        importlib.import_module(name)
        assert any(isinstance(h, logging.NullHandler) for h in logging.getLogger(name).handlers), name


@pytest.mark.parametrize("verbosity, shown", [(-1, ["warning w"]), (0, ["status s", "warning w"]),
                                              (1, ["DEBUG controllers.pid_dnn.pipeline: debug d",
                                                   "INFO controllers.pid_dnn.pipeline: status s",
                                                   "WARNING controllers.pid_dnn.pipeline: warning w"])])
def test_verbosity_picks_the_lines_on_stderr(verbosity, shown, capsys, cli_logging):
    configure_logging(verbosity)
    configure_logging(verbosity)  # a second call replaces the handler: no line twice
    log = logging.getLogger("controllers.pid_dnn.pipeline")
    log.debug("debug d")
    log.info("status s")
    log.warning("warning w")
    out, err = capsys.readouterr()
    assert out == "" and err.splitlines() == shown


def test_quiet_and_verbose_on_the_command_line(capsys, tmp_path, cli_logging):
    """A job's status lines (here ``record``'s) go to stderr, its results to stdout; -q/--quiet and
    -v/--verbose go before or after the subcommand."""
    argv = ["record", "--output-dir", str(tmp_path), "--seeds", "4", "--duration", "0.05", "--no-eq21",
            "--preset", "default"]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert out == "" and err.startswith(f"  recorded {tmp_path / 'aprbs_4.npz'} (0.05 s, ")
    for quiet in (["--quiet"] + argv, argv + ["-q"]):
        assert main(quiet) == 0
        assert capsys.readouterr() == ("", "")
    assert main(argv + ["--verbose"]) == 0
    assert capsys.readouterr().err.startswith("INFO controllers.pid_dnn.pipeline:   recorded ")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["-q", "-v", "record"])


def _helps(parser: argparse.ArgumentParser):
    yield "pam-gym", parser.format_help()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub.format_help()


#: reStructuredText a docstring may hold but a terminal should not show: ``literals``, roles, links, directives.
_MARKUP = re.compile(r"``|:(ref|mod|func|class|meth|data|attr|doc):`|`[^`\n]+`_|^\s*\.\. \w+::", re.MULTILINE)


def test_every_help_is_plain_text():
    helps = dict(_helps(build_parser()))
    assert len(helps) > 10
    marked = {name: _MARKUP.findall(text) for name, text in helps.items() if _MARKUP.search(text)}
    assert marked == {}
    assert _MARKUP.search("see ``pam-gym bench`` and :mod:`pam_gym`")  # the check sees what it looks for
