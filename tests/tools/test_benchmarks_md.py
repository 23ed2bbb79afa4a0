"""Each bench script rewrites only its own section of BENCHMARKS.md."""

from __future__ import annotations

from pathlib import Path

from tools.benchmarks_md import write_section


def test_a_new_section_is_appended_and_an_existing_one_replaced_in_place(tmp_path: Path) -> None:
    path = tmp_path / "BENCHMARKS.md"
    path.write_text("# Benchmarks\n\nHand-written intro.\n", encoding="utf-8")
    write_section("a", "Section A", "first", path)
    write_section("b", "Section B", "second", path)
    write_section("a", "Section A", "third\n", path)
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# Benchmarks\n\nHand-written intro.\n")
    assert text.count("## Section A") == 1 and "first" not in text
    assert text.index("<!-- a:begin -->\nthird\n<!-- a:end -->") < text.index("## Section B")
    assert "<!-- b:begin -->\nsecond\n<!-- b:end -->" in text
