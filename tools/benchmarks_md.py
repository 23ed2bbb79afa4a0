"""BENCHMARKS.md is written by the scripts in bench/: each owns one section between its markers
(`<!-- NAME:begin -->` ... `<!-- NAME:end -->`) and rewrites only that, so hand-written text around
the sections stays."""

from __future__ import annotations

from pathlib import Path

BENCHMARKS_MD = Path(__file__).resolve().parents[1] / "BENCHMARKS.md"


def write_section(name: str, heading: str, body: str, path: Path = BENCHMARKS_MD) -> Path:
    """Replace section `name` with `body`; a new section goes at the end under `## heading`."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    text = path.read_text(encoding="utf-8") if path.exists() else "# Benchmarks\n"
    block = f"{begin}\n{body.rstrip()}\n{end}"
    if begin in text and end in text:
        start, stop = text.index(begin), text.index(end) + len(end)
        text = text[:start] + block + text[stop:]
    else:
        text = text.rstrip("\n") + f"\n\n## {heading}\n\n{block}\n"
    path.write_text(text, encoding="utf-8")
    return path
