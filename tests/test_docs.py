"""The README and docs/ cannot rot: their snippets run, their links resolve, their commands exist.

* Every ```python block of README.md and docs/*.md runs as written, in a fresh namespace and an
  empty working folder. A block that cannot run in a test (it needs a bench, a trained run folder,
  minutes of CPU) starts with the line ``# doc-test: skip (why)``; it is still compiled.
* Every relative link and image points to an existing file, and every ``#anchor`` to a heading of
  its page (GitHub's heading ids).
* Every ``pam-gym SUBCOMMAND`` in a shell block or an inline code span is a subcommand of
  ``python -m pam_gym_cli --help``, and every ``--option`` written after it is one of its options.
"""

from __future__ import annotations

import contextlib
import io
import re
import runpy
import sys
from collections import Counter
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SKIP_MARKER = "# doc-test: skip"
SHELL_LANGUAGES = {"bash", "sh", "shell", "console"}
FENCE = re.compile(r"^```(\S*)\s*$")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
INLINE_CODE = re.compile(r"`([^`\n]+)`")
OPTION = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")


def blocks(page: Path) -> list[tuple[str, int, str]]:
    """The fenced code blocks of a page: (language, first line number of the code, code)."""
    found, language, start, lines = [], None, 0, []
    for number, line in enumerate(page.read_text().splitlines(), start=1):
        fence = FENCE.match(line)
        if language is None and fence:
            language, start, lines = fence.group(1).lower(), number + 1, []
        elif language is not None and line.rstrip() == "```":
            found.append((language, start, "\n".join(lines) + "\n"))
            language = None
        elif language is not None:
            lines.append(line)
    assert language is None, f"{page.name}: code block from line {start} is never closed"
    return found


def prose(page: Path) -> list[tuple[int, str]]:
    """The lines of a page outside fenced code blocks, with their numbers."""
    kept, inside = [], False
    for number, line in enumerate(page.read_text().splitlines(), start=1):
        if FENCE.match(line) or (inside and line.rstrip() == "```"):
            inside = not inside
        elif not inside:
            kept.append((number, line))
    return kept


def heading_ids(page: Path) -> set[str]:
    """GitHub's ids of a page's headings: lower case, punctuation dropped, spaces to hyphens, repeats numbered."""
    ids, seen = set(), Counter()
    for _, line in prose(page):
        heading = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if heading:
            slug = re.sub(r"[^\w\- ]", "", heading.group(1).lower()).replace(" ", "-")
            ids.add(slug if not seen[slug] else f"{slug}-{seen[slug]}")
            seen[slug] += 1
    return ids


def name(page: Path) -> str:
    return str(page.relative_to(ROOT))


PYTHON_BLOCKS = [pytest.param(page, line, code, id=f"{name(page)}:{line}")
                 for page in PAGES for language, line, code in blocks(page) if language == "python"]


def test_the_docs_have_runnable_snippets():
    assert len(PAGES) >= 10
    runnable = [p for p in PYTHON_BLOCKS if not p.values[2].startswith(SKIP_MARKER)]
    assert sum(p.values[0].name == "README.md" for p in runnable) >= 3


@pytest.mark.parametrize("page, line, code", PYTHON_BLOCKS)
def test_python_snippet_runs(page, line, code, tmp_path, monkeypatch):
    compiled = compile("\n" * (line - 1) + code, str(page), "exec")  # tracebacks point at the page's line
    if code.startswith(SKIP_MARKER):
        assert page.name != "README.md", "every README snippet runs: move a slow or bench-only one to its page"
        pytest.skip(code.splitlines()[0])
    monkeypatch.chdir(tmp_path)  # a snippet's files land in a folder of its own
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))  # and its Minari datasets
    monkeypatch.setenv("MPLBACKEND", "Agg")
    exec(compiled, {"__name__": "__main__"})


def test_a_broken_snippet_fails(tmp_path):
    """The runner above reports the page's own line for an error (checks the line offset)."""
    page = tmp_path / "page.md"
    page.write_text("text\n\n```python\nx = 1\nundefined_name\n```\n")
    (_, line, code), = blocks(page)
    with pytest.raises(NameError) as caught:
        exec(compile("\n" * (line - 1) + code, str(page), "exec"), {})
    assert caught.traceback[-1].lineno + 1 == 5


def links(page: Path) -> list[tuple[int, str]]:
    """Every link target of a page's prose, outside inline code."""
    return [(number, target) for number, line in prose(page)
            for target in LINK.findall(INLINE_CODE.sub("", line))]


@pytest.mark.parametrize("page", PAGES, ids=name)
def test_links_resolve(page):
    broken = []
    for number, target in links(page):
        if re.match(r"^[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            broken.append(f"{name(page)}:{number}: {target} (no file {path})")
        elif anchor and anchor not in heading_ids(file):
            broken.append(f"{name(page)}:{number}: {target} (no heading #{anchor} in {file.name})")
    assert not broken, "\n".join(broken)


def test_link_checker_sees_a_broken_link(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# A title: `code`\n\n[ok](#a-title-code) [bad](missing.md) `[not a link](x.md)`\n")
    assert links(page) == [(3, "#a-title-code"), (3, "missing.md")]
    assert heading_ids(page) == {"a-title-code"}


@cache
def help_text(*arguments: str) -> str:
    """What ``python -m pam_gym_cli ARGUMENTS --help`` prints (run in this process: one import)."""
    out, argv = io.StringIO(), sys.argv
    sys.argv = ["pam-gym", *arguments, "--help"]
    try:
        with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as ended:
            runpy.run_module("pam_gym_cli", run_name="__main__", alter_sys=False)
    finally:
        sys.argv = argv
    assert ended.value.code == 0, out.getvalue()
    return out.getvalue()


def subcommands() -> set[str]:
    listing = help_text().split("positional arguments:", 1)[1].split("options:", 1)[0]
    return set(re.findall(r"^ {4}([a-z][a-z0-9-]*)", listing, flags=re.MULTILINE))


def commands(page: Path) -> list[tuple[int, str]]:
    """Every ``pam-gym ...`` command a page names: shell-block lines (comments cut) and inline code."""
    found = []
    for language, start, code in blocks(page):
        if language in SHELL_LANGUAGES:
            for offset, line in enumerate(code.splitlines()):
                command = line.split(" #", 1)[0].strip().removeprefix("$ ")
                if command.startswith("pam-gym "):
                    found.append((start + offset, command))
    for number, line in prose(page):
        found += [(number, span) for span in INLINE_CODE.findall(line) if span.startswith("pam-gym ")]
    return found


def test_the_cli_lists_its_subcommands():
    assert {"bench", "sweep", "train-dnn", "identify"} <= subcommands()


@pytest.mark.parametrize("page", PAGES, ids=name)
def test_named_subcommands_and_options_exist(page):
    known, wrong = subcommands(), []
    for number, command in commands(page):
        word = command.split()[1]
        if word.startswith("-") or word.isupper():  # `pam-gym --help`, `pam-gym SUBCOMMAND --help`
            continue
        if word not in known:
            wrong.append(f"{name(page)}:{number}: `pam-gym {word}` is no subcommand (known: {sorted(known)})")
            continue
        options = set(OPTION.findall(help_text(word))) | {"--help"}
        wrong += [f"{name(page)}:{number}: `pam-gym {word}` has no option {option}"
                  for option in OPTION.findall(command) if option not in options]
    assert not wrong, "\n".join(wrong)
