"""Defect classes from the scanner's signatures, and their confusion matrix (issue 24).

Synthetic deflection maps of known physics (a collimated beam per sample, one bin, with a
seeded noise floor of about one count per bin) check the signatures' normalisation: an
absorber that leaves a beam 1 % of its light redirects nothing — its noise floor over 81
bins is no scatter — while a bubble fans a third of the incident power over the detector.
The slow test runs the confusion bench itself on the quick suite's gob (±30° detector).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from pipeline.optics import beam_moments
from sim.scene import load_scene
from station.evaluation import confusion as cm
from station.evaluation.suite import load_suite
from station.inspection import lens

M, J = 24, 9


def _processed(counts: np.ndarray) -> SimpleNamespace:
    w, power, spread = beam_moments(counts, 20.0)
    x = (np.arange(M) - M / 2) * 0.5
    return SimpleNamespace(beams={"w": w, "power": power, "spread": spread, "map": counts,
                                  "max_angle_deg": np.asarray(20.0)},
                           x_mm=x, y_mm=x.copy(), mask=np.ones((M, M), bool))


def _map(rng: np.random.Generator) -> np.ndarray:
    counts = rng.poisson(1.0, (M, M, J, J)).astype(np.float64)  # the detector's floor
    counts[:, :, J // 2, J // 2] += 4000.0
    return counts


def _classes(counts: np.ndarray, regions: list[tuple[slice, slice]]) -> list[dict]:
    labels = np.zeros((M, M), np.int32)
    defects = []
    for i, (r, c) in enumerate(regions):
        labels[r, c] = i + 1
        defects.append({"length_mm": 1.5, "width_mm": 1.5})
    lens.classify(defects, labels, _processed(counts), None, np.ones((M, M), bool))
    return defects


def test_an_absorbers_noise_floor_is_no_scatter_and_a_bubble_scatters():
    rng = np.random.default_rng(0)
    counts = _map(rng)
    absorber, bubble = (slice(4, 7), slice(4, 7)), (slice(15, 18), slice(15, 18))
    counts[4:7, 4:7, J // 2, J // 2] = rng.poisson(40.0, (3, 3))  # 1 % of the beam left
    fanned = rng.multinomial(1200, np.full(J * J, 1 / (J * J)), (3, 3)).reshape(3, 3, J, J)
    counts[15:18, 15:18] = rng.poisson(1.0, (3, 3, J, J)) + fanned  # 30 % over all bins
    a, b = _classes(counts, [absorber, bubble])
    assert a["class"] == "inclusion", a["signature"]
    assert a["signature"]["power_ratio"] < 0.05  # 1 % of the beam and the floor
    assert abs(a["signature"]["scatter"]) < 0.01  # (its own-power share would be ~0.7)
    assert b["class"] == "bubble", b["signature"]
    assert b["signature"]["scatter"] > 0.2
    # a grey absorber: 40 % of the light, its direction kept
    counts = _map(rng)
    counts[4:7, 4:7, J // 2, J // 2] *= 0.4
    (g,) = _classes(counts, [absorber])
    assert g["class"] == "inclusion" and 0.35 < g["signature"]["power_ratio"] < 0.45


def test_a_bend_without_loss_is_shape_against_the_local_field():
    """No lens fit (a flat part): the plane through the ring's mean deflections is the
    field a beam should follow; a beam moved two bins with its power kept is bent."""
    rng = np.random.default_rng(1)
    counts = _map(rng)
    counts[10:13, 10:13, J // 2, J // 2] -= 4000.0
    counts[10:13, 10:13, J // 2, J // 2 + 2] += 4000.0
    (s,) = _classes(counts, [(slice(10, 13), slice(10, 13))])
    assert s["class"] == "shape", s["signature"]
    assert s["signature"]["bent_share"] == pytest.approx(9 / 25)  # of the grown 5×5
    assert s["signature"]["misdirected"] > 0.9


def test_class_at_takes_the_detection_covering_most_of_the_truth():
    labels = np.zeros((10, 10), np.int32)
    labels[2:4, 2:4] = 1
    labels[4:8, 4:8] = 2
    truth = np.zeros((10, 10), bool)
    truth[4:7, 3:7] = True
    defects = [{"class": "bubble", "signature": {"a": 1}},
               {"class": "scratch", "signature": {"b": 2}}]
    assert lens.class_at(truth, labels, defects) == {"class": "scratch",
                                                     "signature": {"b": 2}}
    assert lens.class_at(np.zeros((10, 10), bool), labels, defects) == {}


def test_truth_kinds_matrix_and_recall():
    scene = load_scene({"name": "t", "object": {"kind": "plate", "width_mm": 20, "height_mm": 20,
                                                "thickness_mm": 3},
                        "defects": [{"kind": "absorber", "name": "a"},
                                    {"kind": "absorber", "name": "g",
                                     "absorption_per_mm": 1.0}]})
    assert cm.truth_kind(scene, "a", "absorber") == "opaque absorber"
    assert cm.truth_kind(scene, "g", "absorber") == "grey absorber"
    assert cm.truth_kind(scene, "x", "surface_cut") == "surface cut"
    rows = [{"variant": "CMD", "kind": "bubble", "found": True, "class": "bubble"},
            {"variant": "CMD", "kind": "bubble", "found": True, "class": "inclusion"},
            {"variant": "CMD", "kind": "bubble", "found": False, "class": None},
            {"variant": "PSD", "kind": "bubble", "found": True, "class": "shape"}]
    m = cm.matrix(rows, "CMD")
    assert m["bubble"] == {"bubble": 1, "inclusion": 1, "scratch": 0, "shape": 0,
                           "unknown": 0, "missed": 1}
    assert cm.recall(m["bubble"], "bubble") == (1, 2)  # the missed one is not a class error
    md = cm.markdown({"variants": ["CMD"], "families": ["lens"], "rows": [
        {**r, "family": "lens", "part": "p", "name": "n", "signature": {"scatter": 0.3}}
        for r in rows if r["variant"] == "CMD"]})
    assert "| bubble | 1 | 1 | 0 | 0 | 0 | 1 | 1/2 = 50 % |" in md
    assert "scatter 0.3" in md


@pytest.mark.slow
def test_confusion_bench_on_the_gob():
    """The gob of the quick suite, CMD with the taught per-pixel model: its two opaque
    particles are inclusions and its first bubble (±30° detector) a bubble."""
    suite = load_suite("quick")
    res = cm.run_confusion(suite, variants=["CMD k·σ per pixel"], families=["gob"])
    by = {r["name"]: r for r in res["rows"]}
    assert by["particle-1"]["found"] and by["particle-1"]["class"] == "inclusion"
    assert by["particle-2"]["found"] and by["particle-2"]["class"] == "inclusion"
    assert by["bubble-1"]["found"] and by["bubble-1"]["class"] == "bubble", by["bubble-1"]
