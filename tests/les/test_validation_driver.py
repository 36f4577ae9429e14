"""bench/les_validation.py: figures beside targets, plots and the generated docs section.

Only the numerics part runs here (seconds); the others are the long validations.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import les_validation  # noqa: E402

pytestmark = pytest.mark.validation


def test_driver_writes_figures_plots_and_keeps_the_hand_written_notes(tmp_path):
    docs = tmp_path / "validation.md"
    docs.write_text("# LES validation\n\nHand-written notes.\n")
    argv = ["--parts", "numerics", "--out", str(tmp_path / "out"), "--docs", str(docs)]
    assert les_validation.main([*argv, "--json", str(tmp_path / "v.json")]) == 0
    summary = json.loads((tmp_path / "v.json").read_text())["results"]["figures"]["numerics"]
    assert len(summary) == 5 and all(f["met"] for f in summary), summary
    png = tmp_path / "validation" / "numerics.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = docs.read_text()
    assert "Hand-written notes." in text
    assert text.count(les_validation.BEGIN) == 1 and text.count(les_validation.END) == 1
    assert "| Taylor-Green (x-y, spectral) amplitude error at t = 1 |" in text
    # regenerating from the saved part replaces the section instead of appending another
    docs.write_text(text + "\nMore notes after the section.\n")
    assert les_validation.main([*argv, "--reuse"]) == 0
    again = docs.read_text()
    assert again.count(les_validation.BEGIN) == 1 and "More notes after the section." in again


def test_unknown_part_is_refused(tmp_path):
    with pytest.raises(SystemExit):
        les_validation.main(["--parts", "numerics,nope", "--docs", "-", "--out", str(tmp_path)])
