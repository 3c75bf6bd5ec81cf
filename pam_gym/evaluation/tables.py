"""Result tables: rows of (policy, scenario, metrics) to print, save as CSV or JSON and compare."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pam_gym.evaluation.metrics import UNITS

__all__ = ["ResultsTable"]


class ResultsTable:
    """Rows of (policy, scenario, metrics): print, save as CSV or JSON, compare."""

    def __init__(self, rows: list[dict[str, Any]] | None = None) -> None:
        self.rows: list[dict[str, Any]] = list(rows or [])

    def add(self, policy: str, scenario: str, metrics: dict[str, Any]) -> None:
        self.rows.append({"policy": policy, "scenario": scenario,
                          **{k: float(v) for k, v in metrics.items() if np.ndim(v) == 0}})

    def extend(self, other: "ResultsTable") -> None:
        self.rows.extend(other.rows)

    def metric(self, policy: str, scenario: str, name: str) -> float:
        for row in self.rows:
            if row["policy"] == policy and row["scenario"] == scenario:
                return row[name]
        raise KeyError(f"no row for policy {policy!r} on scenario {scenario!r}")

    def columns(self) -> list[str]:
        cols: list[str] = []
        for row in self.rows:
            cols.extend(k for k in row if k not in cols)
        return cols

    def format(self, names: Sequence[str] = ("itae", "ise", "iae", "rms_error_mm", "max_error_mm",
                                             "saturation_fraction")) -> str:
        names = [n for n in names if any(n in r for r in self.rows)]
        head = ["policy", "scenario"] + [f"{n} [{UNITS.get(n, '')}]" for n in names]
        body = [[r["policy"], r["scenario"]] + [_fmt(r.get(n, math.nan)) for n in names] for r in self.rows]
        widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
        lines = ["  ".join(str(x).ljust(w) for x, w in zip(line, widths)) for line in [head] + body]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.format()

    def to_csv(self, path: str | Path | None = None) -> str:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=self.columns())
        writer.writeheader()
        writer.writerows(self.rows)
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(buf.getvalue())
        return buf.getvalue()

    def to_json(self, path: str | Path | None = None) -> str:
        text = json.dumps({"units": UNITS, "rows": self.rows}, indent=2)
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(text)
        return text

    @classmethod
    def from_json(cls, text: str) -> "ResultsTable":
        """A table from the text :meth:`to_json` wrote."""
        return cls(json.loads(text)["rows"])

    @classmethod
    def load(cls, path: str | Path) -> "ResultsTable":
        """A table from a JSON file :meth:`to_json` wrote."""
        return cls.from_json(Path(path).read_text())

    def relative_to(self, baseline: str, name: str = "itae") -> dict[tuple[str, str], float]:
        """``name`` of every row divided by the baseline policy's on the same scenario."""
        base = {r["scenario"]: r[name] for r in self.rows if r["policy"] == baseline}
        return {(r["policy"], r["scenario"]): r[name] / base[r["scenario"]]
                for r in self.rows if r["scenario"] in base}


def _fmt(v: float) -> str:
    if isinstance(v, str):
        return v
    if not math.isfinite(v):
        return "nan"
    return f"{v:.4g}"
