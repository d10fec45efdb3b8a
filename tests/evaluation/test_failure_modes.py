"""The orderings and failure modes the thesis reports, on the simulated lens family.

Never timings. Each test names the thesis statement it checks. The numbers come from
the small suite (64×64 samples, the devices' noise model, seeded), so they are
deterministic; the margins are the Rose criterion (CNR 5), not tuned values.
"""

from __future__ import annotations

import asyncio

import pytest

from pipeline.metrics import ROSE_CNR
from station.evaluation.acquire import Acquirer
from station.evaluation.runner import VariantRunner
from station.evaluation.stability import perturb_scene
from tests.evaluation.conftest import cnr_of


def test_emd_blind_to_pure_absorber_cmd_not(small_accuracy):
    # 6.1.3.2 (gob, region 1): "Due to the normalization, the EMD ... is not sensitive to
    # absorbing defects which do not cause any scattering." A grey absorber attenuates
    # the beam without deflecting it: EMD sees nothing, the un-normalised CMD does.
    emd = cnr_of(small_accuracy, "EMD", "lens-grey-absorber", "grey-absorber")
    cmd = cnr_of(small_accuracy, "CMD", "lens-grey-absorber", "grey-absorber")
    assert emd["cnr"] < ROSE_CNR and not emd["found"]
    assert cmd["cnr"] >= ROSE_CNR and cmd["found"]


def test_psd_blind_to_pure_absorber(small_accuracy):
    # 6.2.2: the mean deflection of an attenuated beam is unchanged.
    psd = cnr_of(small_accuracy, "PSD", "lens-grey-absorber", "grey-absorber")
    assert psd["cnr"] < ROSE_CNR and not psd["found"]


def test_psd_weaker_on_broad_symmetric_scattering(small_accuracy):
    # 6.2.1: defects whose "deflection distributions have a broad intensity profile ...
    # cannot be distinguished from a distinct peak by means of the PSD signals". A finely
    # rough scratch broadens every beam symmetrically: the distribution-based gradient
    # (EMD) reveals it, the PSD's mean does not.
    psd = cnr_of(small_accuracy, "PSD", "lens-scratch", "scratch")
    emd = cnr_of(small_accuracy, "EMD", "lens-scratch", "scratch")
    assert psd["cnr"] < ROSE_CNR and not psd["found"]
    assert emd["cnr"] >= ROSE_CNR and emd["found"]
    assert emd["cnr"] > psd["cnr"]


def test_cmd_beats_euclidean_and_emd_on_scatterers_and_absorbers(small_accuracy):
    # 6.1.3.1 / 6.1.3.2: CMD above EMD on the inclusion and the absorbers; the Euclidean
    # distance barely reveals anything ("justifies the usage of complex distance functions").
    for part, defect in [("lens-biconvex-bubble", "bubble-center"),
                         ("lens-biconvex-bubble", "bubble-border"),
                         ("lens-biconvex-absorber", "absorber-center"),
                         ("lens-biconvex-absorber", "absorber-border")]:
        cmd = cnr_of(small_accuracy, "CMD", part, defect)["cnr"]
        emd = cnr_of(small_accuracy, "EMD", part, defect)["cnr"]
        euc = cnr_of(small_accuracy, "Euclidean", part, defect)["cnr"]
        assert cmd >= ROSE_CNR > euc, (part, defect, cmd, euc)
        assert cmd > emd, (part, defect, cmd, emd)


def test_no_false_rejects_on_the_nominal_lot(small_accuracy):
    for row in small_accuracy["rows"]:
        assert row["false_reject_rate"] == 0.0, (row["variant"], row["lot_reasons"])


def _run(coro):
    return asyncio.run(coro)


@pytest.fixture(scope="module")
def cmd_runner(small_suite):
    family = small_suite.family("lens")
    variant = next(v for v in small_suite.variants if v.label == "CMD")
    runner = VariantRunner(small_suite, family, variant, Acquirer(small_suite.noise))
    _run(runner.teach())
    return runner


def test_gradient_robust_to_shift_and_geometry_variation(cmd_runner):
    # 6.1.4 Robustness: "Variations of the test object's geometry or its placement in the
    # measurement field ... are irrelevant" for the deflection-map gradient.
    good = cmd_runner.family.good_scene()
    lot = [perturb_scene(perturb_scene(good, "variation_scale", 10.0).instance(10 + k),
                         "shift_x_mm", 2.0) for k in range(3)]
    verdicts = [_run(cmd_runner.run_part(s, "robust-lot", 10 + k)).verdict
                for k, s in enumerate(lot)]
    assert verdicts == ["OK"] * 3
    bubble = perturb_scene(cmd_runner.family.parts[0].load(), "shift_x_mm", 2.0)
    out = _run(cmd_runner.run_part(bubble, "robust-bubble", 0))
    assert out.verdict == "NOK"
    assert all(d["found"] and d["cnr"] >= ROSE_CNR for d in out.defects)


def test_gradient_blind_to_global_ior_change(cmd_runner):
    # 7.2.1.1: a global index change alters no local deflection discontinuity, so the
    # gradient passes a part whose index is 10 % too high.
    good = cmd_runner.family.good_scene()
    parts = [perturb_scene(good.instance(20 + k), "ior_rel", 0.10) for k in range(2)]
    assert [_run(cmd_runner.run_part(s, "ior-lot", 20 + k)).verdict
            for k, s in enumerate(parts)] == ["OK", "OK"]
