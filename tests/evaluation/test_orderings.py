"""Thesis orderings counted honestly: cells measuring different quantities are marked
non-comparable with the reason and left out of the count (station.evaluation.thesis)."""

from __future__ import annotations

from station.evaluation.report import thesis_markdown
from station.evaluation.thesis import compare


def _row(family, variant, part, defect, cnr):
    return {"family": family, "variant": variant,
            "parts": [{"part": part, "defects": [{"name": defect, "cnr": cnr}]}]}


def test_bright_field_cells_are_not_counted_and_say_why():
    acc = {"noise_model": "test", "rows": [
        _row("lens", "EMD", "lens-biconvex-bubble", "bubble-center", 3.0),
        _row("lens", "CMD", "lens-biconvex-bubble", "bubble-center", 9.0),
        _row("lens", "bright field", "lens-biconvex-bubble", "bubble-center", 30.0)]}
    table = next(t for t in compare(acc) if t["key"] == "6.1.3.1")
    bubble = table["regions"][1]
    assert set(bubble["noncomparable"]) == {"Telecentric camera"}
    assert "maximum" in bubble["noncomparable"]["Telecentric camera"]
    # CMD > EMD as in the thesis: the one comparable pair agrees
    assert (bubble["pairs_agree"], bubble["pairs"]) == (1, 1)
    # counted over every cell the bright field's pairs disagree (30 > 9 > 3 vs 0.22)
    assert (bubble["pairs_all_agree"], bubble["pairs_all"]) == (1, 3)
    md = thesis_markdown(acc)
    assert "0.22 / **30.0** (n/c1)" in md
    assert "Non-comparable cells" in md and "1 of 1 comparable method pairs" in md
    assert "included: 1 of 3" in md
