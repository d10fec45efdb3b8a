"""The fusion bench against thesis 6.3.4: the orderings the issue asks for, and the lot."""

from __future__ import annotations

import pytest

from station.evaluation import fusion

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def result():
    return fusion.run_fusion_accuracy(lot_parts=2)


def _regions(res):
    return [r for t in res["tables"] for r in t["regions"]]


def test_snr_fusion_is_best_on_every_scattering_defect(result):
    for r in _regions(result):
        if "absorbing" in r["role"]:
            continue  # the absorbing inclusion: see docs/benchmarks.md (ours: bright field)
        ours = r["ours"]
        assert r["best_ours"] == "SNR-based weighted fusion", r
        assert ours["SNR-based weighted fusion"] > ours["Noise-based selective fusion"], r


def test_noise_fusion_beats_the_all_channel_dark_field_inside_reflection_zones(result):
    in_zones = [r for r in _regions(result) if "ripple zone" in r["role"]]
    assert len(in_zones) == 2
    for r in in_zones:
        assert r["ours"]["Noise-based selective fusion"] > 5 * r["ours"]["All channel dark field"]


def test_good_parts_are_not_rejected_and_the_tables_are_complete(result):
    assert {t["key"] for t in result["tables"]} == {"6.3.4.1", "6.3.4.2", "6.3.4.3"}
    for m in ("fusion-noise", "fusion-snr"):
        assert result["lot"][m] == {"parts": 2, "false_rejects": 0}
    assert result["pairs"] == 42 and 0 <= result["pairs_agree"] <= 42
    md = fusion.fusion_markdown(result)
    assert "Table 6.3.4.3" in md and "orderings agreeing" in md


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="lot_parts"):
        fusion.run_fusion_accuracy(lot_parts=-1)
    with pytest.raises(ValueError, match="unknown fusion sweep"):
        fusion.run_fusion_stability(sweeps={"tilt": (0.0,)})
