"""The versioned JSON files of pam-gym (plant parameters, bench calibrations, NI card
configurations, networks, gains, tuned parameters, PSO checkpoints): reading one, and checking
its ``format`` and ``version`` header, with messages that name the file and what it is not."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

__all__ = ["read_json", "check_header", "read_fields"]


def _advised(message: str, advice: str) -> str:
    return f"{message}; {advice}" if advice else message


def read_json(path: str | os.PathLike[str], kind: str, error: type[Exception] = ValueError,
              advice: str = "") -> Any:
    """The JSON value in the file at ``path`` (``kind`` names the file type in the message,
    ``advice`` says what to do about a bad file)."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError both are
        raise error(_advised(f"{path} is not a {kind}: not JSON ({exc})", advice)) from None


def check_header(data: Any, source: str, kind: str, file_format: str, version: int, version_name: str,
                 error: type[Exception] = ValueError, advice: str = "") -> None:
    """``error`` unless ``data`` is a JSON object of ``file_format`` at ``version`` exactly (an int)."""
    if not isinstance(data, dict) or data.get("format") != file_format:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise error(_advised(f"{source} is not a {kind}: format {found!r}, expected {file_format!r}", advice))
    found_version = data.get("version")
    if type(found_version) is not int or found_version != version:
        raise error(_advised(f"{source} has {version_name} version {found_version!r}; this pam-gym reads "
                             f"version {version}", advice))


def read_fields(data: dict[str, Any], source: str, units: dict[str, str], *, required: bool) -> dict[str, Any]:
    """The values of a versioned file's unit-tagged ``"fields"`` (``{name: {"value": v, "unit": u, ...}}``),
    each checked against its unit in ``units``; ``required``: every field of ``units`` must be there.
    A ``ValueError`` names ``source`` and the entry that is wrong."""
    fields = data.get("fields")
    if not isinstance(fields, dict):
        raise ValueError(f"{source}: 'fields' must be an object of {{field: {{\"value\": ..., \"unit\": ...}}}}, "
                         f"got {fields!r}")
    unknown = sorted(set(fields) - set(units))
    missing = [name for name in units if name not in fields] if required else []
    if unknown or missing:
        raise ValueError(f"{source}: unknown fields {unknown}, missing fields {missing}; the fields are "
                         f"{list(units)}")
    values = {}
    for name, entry in fields.items():
        if not isinstance(entry, dict) or "value" not in entry or "unit" not in entry:
            raise ValueError(f"{source}: field {name!r} must be {{\"value\": ..., \"unit\": {units[name]!r}}}, "
                             f"got {entry!r}")
        if entry["unit"] != units[name]:
            raise ValueError(f"{source}: field {name!r} is in {entry['unit']!r}, expected {units[name]!r}")
        values[name] = entry["value"]
    return values
