"""Writes a benchmark's results as benchmarks/results/NAME.json (the raw figures) and NAME.md
(the table for docs/benchmarks.md), and prints the table."""

from __future__ import annotations

import json
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def save(name: str, res: dict, title: str, header: list[str], rows: list[list[str]]) -> str:
    """``res`` to NAME.json; ``title``, then a Markdown table of ``header`` and ``rows`` (cells
    already formatted) to NAME.md; returns the table's text."""
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(res, indent=1))
    lines = [title, "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    text = "\n".join(lines) + "\n"
    (RESULTS / f"{name}.md").write_text(text)
    print(text, end="")
    return text
