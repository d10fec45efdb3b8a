"""The score PNG: score ÷ threshold on one fixed colour map for every part, y up.

An OK part (every judged pixel below its threshold) has no pixel in the hot half of the
map; a NOK part's defect pixels are all hot, on the same scale — whatever each image's
own range. Older artifacts without a stored threshold still render (own percentiles).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from station.store import artifacts


def _rgb(folder) -> np.ndarray:
    png = artifacts.render_png(folder)
    return cv2.imread(str(png), cv2.IMREAD_COLOR)[..., ::-1].astype(int)


def _hot(rgb: np.ndarray) -> np.ndarray:
    """Pixels in the hot half of the map (at or above the threshold): red over blue."""
    return rgb[..., 0] > rgb[..., 2] + 20


def _part(seed: int, defect: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    h, w = 40, 48
    thr = rng.uniform(0.5, 2.0, (h, w)).astype(np.float32)       # per-pixel k·σ threshold
    score = (thr * rng.uniform(0.0, 0.95, (h, w))).astype(np.float32)
    mask = np.zeros((h, w), bool)
    mask[4:36, 4:44] = True
    labels = np.zeros((h, w), np.int32)
    if defect:
        score[6:10, 30:36] = thr[6:10, 30:36] * 1.6                # near the smallest y
        labels[6:10, 30:36] = 1
    return score, mask, labels, thr


def test_ok_part_is_calm_and_nok_defect_is_hot_on_one_scale(tmp_path):
    ok = _part(1, defect=False)
    nok = _part(2, defect=True)
    artifacts.write_artifacts(tmp_path / "ok", ok[0] * 50, ok[1], ok[2], threshold=ok[3] * 50)
    artifacts.write_artifacts(tmp_path / "nok", *nok[:3], threshold=nok[3])
    rgb_ok, rgb_nok = _rgb(tmp_path / "ok"), _rgb(tmp_path / "nok")
    assert rgb_ok.shape == rgb_nok.shape                       # 40 × 48 → ×7 to ≥ 256 px
    scale = rgb_ok.shape[0] // 40
    assert not _hot(rgb_ok).any()                              # scaled ×50: still calm
    hot = _hot(rgb_nok)
    # y up: rows 6..9 (the smallest y) are drawn near the bottom of the image.
    rows, cols = np.nonzero(hot)
    assert rows.min() >= (40 - 10) * scale - 1 and rows.max() <= (40 - 6) * scale
    assert cols.min() >= 30 * scale - 1 and cols.max() <= 36 * scale
    inner = rgb_nok[(40 - 8) * scale, 32 * scale]              # inside the defect
    assert inner[0] > 200 and inner[2] < 200
    # Pixels not judged are grey, whatever their score.
    corner = rgb_nok[-1, 0]
    assert corner[0] == corner[1] == corner[2]


def test_lut_is_split_at_the_threshold():
    lut = artifacts.threshold_lut()
    assert lut.shape == (256, 3)
    assert (lut[:128, 2] > lut[:128, 0]).all()                 # below: blues
    assert (lut[128:, 0] > lut[128:, 2]).all()                 # at/above: yellow → red
    assert artifacts.RATIO_MAX == pytest.approx(2.0)


def test_artifacts_without_a_threshold_still_render(tmp_path):
    score, mask, labels, _ = _part(3, defect=True)
    artifacts.write_artifacts(tmp_path, score, mask, labels)
    rgb = _rgb(tmp_path)
    assert rgb.shape[0] >= 256 and _hot(rgb).any()
