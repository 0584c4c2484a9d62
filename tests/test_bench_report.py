"""tracker.bench.report: sections of the benchmarks file are written, replaced one at a time, stamped."""

from __future__ import annotations

from pathlib import Path

import pytest

from tracker.bench.__main__ import build_parser
from tracker.bench.render import markdown as render_markdown
from tracker.bench.report import DOCS_BENCHMARKS, DocsTarget, Stamp, current_stamp, write_section

STAMP = Stamp(commit="abc1234", cpu="Test CPU 3000", cores=2, python="3.11.2", date="2026-01-02")


def test_two_sections_one_replaced_the_other_kept(tmp_path: Path) -> None:
    docs = tmp_path / "docs" / "benchmarks.md"
    write_section(docs, "render", "| a | b |\n| --- | --- |\n| 1 | 2 |\n", "python -m tracker.bench render",
                  STAMP)
    write_section(docs, "mesh", "| mesh | s |\n| --- | ---: |\n| tracking | 5.35 |\n",
                  "python -m tracker.bench mesh", STAMP)
    newer = Stamp(commit="def5678+dirty", cpu="Other CPU", cores=16, python="3.12.1", date="2026-02-03")
    write_section(docs, "render", "| a | b |\n| --- | --- |\n| 3 | 4 |\n",
                  "python -m tracker.bench render --seconds 3", newer)
    text = docs.read_text()
    assert text.startswith("# Benchmarks")
    assert text.count("<!-- bench:render -->") == 1 and text.count("<!-- /bench:render -->") == 1
    assert "| 3 | 4 |" in text and "| 1 | 2 |" not in text  # replaced
    assert "| tracking | 5.35 |" in text  # kept
    assert text.index("bench:render") < text.index("bench:mesh")  # a replaced section keeps its place
    assert "    python -m tracker.bench render --seconds 3\n" in text
    assert "Commit `def5678+dirty`; Other CPU, 16 cores; Python 3.12.1; 2026-02-03." in text
    assert "Commit `abc1234`; Test CPU 3000, 2 cores; Python 3.11.2; 2026-01-02." in text  # mesh's
    assert "## Rendering: hypotheses per second" in text and "## Building the body meshes" in text


def test_text_outside_the_sections_is_kept(tmp_path: Path) -> None:
    docs = tmp_path / "benchmarks.md"
    docs.write_text("# Benchmarks\n\nA note by hand.\n\n<!-- bench:scenes -->\nold\n<!-- /bench:scenes -->\n"
                    "\nA closing note.\n")
    write_section(docs, "scenes", "| scene |\n| --- |\n| far |\n", "python -m tracker.bench scenes", STAMP)
    text = docs.read_text()
    assert "A note by hand." in text and "A closing note." in text and "old" not in text
    assert "| far |" in text


def test_the_stamp_of_this_checkout(tmp_path: Path) -> None:
    stamp = current_stamp()
    assert stamp.commit and stamp.cpu and stamp.cores >= 1
    assert stamp.python.count(".") == 2 and len(stamp.date) == 10
    with pytest.raises(ValueError, match="section name"):
        write_section(tmp_path / "b.md", "Bad Name", "x", "cmd", STAMP)


def test_only_the_command_line_points_at_the_tracked_file(tmp_path: Path) -> None:
    args = build_parser().parse_args(["mesh"])
    assert Path(args.docs) == DOCS_BENCHMARKS and not args.no_docs
    assert build_parser().parse_args(["render", "--no-docs"]).no_docs
    target = DocsTarget(tmp_path / "b.md", "python -m tracker.bench render")
    result = {"cases": [{"width": 176, "height": 144, "variant": v, "batch": n, "hypotheses_per_s": r,
                         "speedup_vs_naive": s} for v, n, r, s in
                        (("naive", 1, 800.0, 1.0), ("batched", 16, 1200.0, 1.5))],
              "mesh_triangles": 2998, "gl_renderer": "llvmpipe", "seconds_per_case": 1.5, "window_s": 0.25}
    target.write("render", render_markdown(result))
    text = (tmp_path / "b.md").read_text()
    assert "| 176x144 | 800 | 1,200 (1.50x) |" in text and "renderer llvmpipe" in text
