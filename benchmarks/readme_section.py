"""Rewrite one generated section of README.md: the text between ``<!-- NAME:start -->`` and
``<!-- NAME:end -->`` (the benchmarks' ``--readme`` flag), so the tables there stay generated."""

from __future__ import annotations

from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def write_section(name: str, text: str, readme: Path = README) -> None:
    """Replace section ``name`` of ``readme`` with ``text``; ValueError if its markers are
    missing."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    doc = readme.read_text()
    i, j = doc.find(start), doc.find(end)
    if i < 0 or j < i:
        raise ValueError(f"{readme}: no section {start} … {end}")
    readme.write_text(doc[: i + len(start)] + "\n" + text.strip("\n") + "\n" + doc[j:])
