"""Files that appear whole or not at all (pam_gym.atomic), and the package writing through it alone."""

import re
from pathlib import Path

import pytest

from pam_gym.atomic import atomic_path, write_atomic

ROOT = Path(__file__).resolve().parents[1]


def test_a_write_replaces_the_file_whole_and_a_failed_one_leaves_it_as_it_was(tmp_path):
    path = write_atomic(tmp_path / "deep" / "state.json", '{"iteration": 1}')
    assert path.read_text() == '{"iteration": 1}'
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(path) as tmp:
            tmp.write_text('{"itera')  # Ctrl-C halfway through the next write
            raise KeyboardInterrupt
    assert path.read_text() == '{"iteration": 1}' and [p.name for p in path.parent.iterdir()] == ["state.json"]
    with pytest.raises(FileNotFoundError, match="wrote nothing"):
        with atomic_path(path):
            pass  # a writer that wrote elsewhere (SB3 adds .zip to a path without a suffix)
    write_atomic(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"


def test_the_package_renames_files_over_others_only_through_pam_gym_atomic():
    """Checkpoints, agents, networks, gains and recordings: one helper writes them (temp file in the same
    folder, fsync, os.replace), none by a copy of it."""
    sources = [p for folder in ("pam_gym", "controllers", "pam_experiment", "pam_gym_cli")
               for p in (ROOT / folder).rglob("*.py")]
    renaming = sorted(str(p.relative_to(ROOT)) for p in sources
                      if re.search(r"\bos\.(replace|rename)\(|tempfile\.mkstemp", p.read_text()))
    assert renaming == ["pam_gym/atomic.py"]
