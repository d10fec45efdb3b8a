"""Camera and light-field-generator methods: speed and decoding accuracy (thesis 3.2, 6.4, 7).

``run(quick)`` measures

a) ScatterCount + ScatterWidth (Eq. 6.42-6.45) on a 100×100 × 500×500 sparse
   transport matrix (thesis 6.4.2: 17.9 s for one feature, 18.1 s for both);
b) Gray against plain binary decoding of the coded series under camera noise,
   with camera pixels that straddle two display pixels (the case Gray code is for);
c) the inverse light-field teach (image count, processing time) and the
   processing time of one inspection, on the simulator's biconvex lens
   (thesis 8.1: one image, 0.075 s acquisition);
d) the numbers behind the question whether a compressive transport-matrix
   acquisition is worth building.

Frames come from the simulator's transport matrices with an EMVA-1288-like
noise model (shot noise with 0.5 DN/e⁻, 3 DN read noise); the device stack
(TCP, camera driver) is benchmarked in its own areas.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp

from pipeline import inverse_lf as ilf
from pipeline import ltm
from pipeline import multiplex as mx

_FULL_DN = 3000.0
_DARK_DN = 100.0


def _sigma(img: np.ndarray) -> np.ndarray:
    return np.sqrt(9.0 + 0.5 * np.maximum(img - _DARK_DN, 0.0))


def _timeit(fn, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _synthetic_transport(rng, s: int, p: int, clean_nnz: int, scatter_rows: int,
                         scatter_nnz: int) -> sp.csr_matrix:
    """Clean rows: a small spot of ``clean_nnz`` display pixels; a few rows scatter widely."""
    counts = np.full(s, clean_nnz)
    hot = rng.choice(s, size=scatter_rows, replace=False)
    counts[hot] = scatter_nnz
    indptr = np.concatenate(([0], np.cumsum(counts)))
    start = rng.integers(0, p - scatter_nnz, size=s)
    offs = np.concatenate([np.arange(c) for c in counts])
    indices = (np.repeat(start, counts) + offs).astype(np.int32)
    data = rng.uniform(0.5, 50.0, size=indices.size).astype(np.float32)
    return sp.csr_matrix((data, indices, indptr), shape=(s, p))


def _bench_scatter(quick: bool) -> list[str]:
    rng = np.random.default_rng(0)
    rows = ["| transport 100×100 × 500×500 | nnz | ScatterCount + ScatterWidth | thesis |",
            "|---|---:|---:|---:|"]
    cases = [("spot of 25 px, 1 % pixels scatter over 5000 px", 25, 100, 5000),
             ("spot of 100 px, 5 % pixels scatter over 20000 px", 100, 500, 20000)]
    for label, clean, n_hot, hot_nnz in cases:
        t = _synthetic_transport(rng, 100 * 100, 500 * 500, clean, n_hot, hot_nnz)
        sec = _timeit(lambda t=t: ltm.scatter_features(t, 10.0, image_shape=(100, 100)),
                      3 if quick else 7)
        rows.append(f"| {label} | {t.nnz:,} | {sec * 1e3:.1f} ms | 18.1 s |")
    return rows


def _bench_decoding(quick: bool) -> list[str]:
    rng = np.random.default_rng(0)
    size = 1024
    n_pix = 20000 if quick else 100000
    rows = ["| code | contrast / σ | valid (3σ mask) | error > 1 px among valid | "
            "no mask: error > 1 px | no mask: max error |",
            "|---|---:|---:|---:|---:|---:|"]
    u = rng.integers(0, size - 1, size=n_pix)
    # 30 % of the camera pixels straddle u and u+1 with a random split.
    split = np.where(rng.uniform(size=n_pix) < 0.3, rng.uniform(0, 1, n_pix), 0.0)
    truth = np.where(split > 0.5, u + 1, u)

    def errors(coord):
        err = np.abs(coord - truth)
        # A straddling pixel decoded to either of its two pixels is right.
        return np.where((split > 0) & ((coord == u) | (coord == u + 1)), 0, err)

    for snr in (5.0, 20.0, 100.0):
        signal = 1000.0
        sigma = signal / snr
        for code in ("gray", "binary"):
            planes = mx.coded_bit_planes(size, code=code).astype(np.float32)
            light = (1 - split) * planes[:, u] + split * planes[:, u + 1]
            pat = (signal * light + rng.normal(0, sigma, light.shape))[:, None, :]
            com = (signal * (1 - light) + rng.normal(0, sigma, light.shape))[:, None, :]
            coord, valid = mx.decode_coded_series(pat, com, size=size, noise_sigma=sigma,
                                                  code=code)
            coord, valid = coord[0], valid[0]
            err = errors(coord)
            bad = (err[valid] > 1).mean() if valid.any() else 0.0
            raw, _ = mx.decode_coded_series(pat, com, size=size, noise_sigma=0.0, code=code)
            err_raw = errors(raw[0])
            rows.append(f"| {code} | {snr:g} | {100 * valid.mean():.1f} % | "
                        f"{100 * bad:.2f} % | {100 * (err_raw > 1).mean():.2f} % | "
                        f"{int(err_raw.max())} |")
    return rows


def _bench_inverse_lf(quick: bool) -> list[str]:
    import sim
    from drivers.lfg.patterns import n_bits, stripe_pattern

    base = {"object": {"kind": "lens", "diameter_mm": 25.4, "center_thickness_mm": 5.24,
                       "front_radius_mm": 50.6, "back_radius_mm": -50.6, "ior": 1.51509},
            "camera": {"shape": [64, 64] if quick else [128, 128],
                       "pixel_mm": 0.4 if quick else 0.2, "acceptance_deg": 1.0,
                       "samples_per_pixel": 16}}
    ref = sim.render_camera({**base, "name": "bench-lens-ok"}, "lfg")
    bad = sim.render_camera({**base, "name": "bench-lens-bubble", "defects": [
        {"kind": "bubble", "center_mm": [1.0, -1.0, 0.0], "radius_mm": 0.4}]}, "lfg")
    rng = np.random.default_rng(0)

    def snap(render, pattern):
        mean = render.image(np.asarray(pattern, np.float32)) * _FULL_DN + _DARK_DN
        return mean + rng.normal(0, 1, mean.shape) * _sigma(mean)

    v_n, u_n = ref.emitter_shape
    dark = snap(ref, np.zeros((v_n, u_n), bool))
    series = {}
    for axis, size in (("u", u_n), ("v", v_n)):
        series[axis] = (
            np.array([snap(ref, stripe_pattern((v_n, u_n), kind="gray", axis=axis, bit=b))
                      for b in range(n_bits(size))]),
            np.array([snap(ref, stripe_pattern((v_n, u_n), kind="gray", axis=axis, bit=b,
                                               inverted=True)) for b in range(n_bits(size))]),
        )

    def teach():
        co, valid = {}, np.ones(ref.image_shape, bool)
        for axis, size in (("u", u_n), ("v", v_n)):
            p, c = series[axis]
            co[axis], ok = mx.decode_coded_series(p, c, size=size,
                                                  noise_sigma=_sigma(np.maximum(p, c)).max(0))
            valid &= ok
        return ilf.inverse_light_field(co["u"], co["v"], valid, display_shape=(v_n, u_n)), valid

    t_teach = _timeit(teach, 3)
    field, valid = teach()
    reference = snap(ref, field)
    mask = ilf.inspectable_mask(reference, dark=dark, noise_sigma=_sigma(reference), valid=valid)
    image = snap(bad, field)
    t_inspect = _timeit(lambda: ilf.inspect_inverse_lf(image, reference, mask, dark=dark), 20)
    n_img = ilf.teach_image_count((v_n, u_n))
    h, w = ref.image_shape
    return [
        "| inverse light field | ours | thesis |", "|---|---:|---:|",
        f"| teach images, display {u_n}×{v_n} | {n_img} = 2·({n_bits(u_n)}+{n_bits(v_n)})+2 "
        "| ≈ 25 for a 5000×4000 camera (7.3, one series, no complements) |",
        f"| teach processing (decode both axes + light field), camera {w}×{h} "
        f"| {t_teach * 1e3:.1f} ms | — |",
        f"| teach acquisition at 30 fps | {n_img / 30:.2f} s | < 1 s (7.3) |",
        f"| inspection processing per part, camera {w}×{h} | {t_inspect * 1e3:.2f} ms | — |",
        "| inspection acquisition | 1 image | 1 image, ~0.075 s (Tab. 8.1) |",
        f"| inspectable share of the image | {100 * mask.mean():.0f} % | "
        "(most of the lens body, 7.2.2.2) |",
    ]


def _bench_compressive(quick: bool) -> list[str]:
    import sim

    scene = {"name": "bench-bubbles-subpixel", "seed": 14,
             "object": {"kind": "lens", "diameter_mm": 25.4, "center_thickness_mm": 5.24,
                        "front_radius_mm": 50.6, "back_radius_mm": -50.6, "ior": 1.51509},
             "defects": [{"kind": "bubble", "center_mm": [0.0, 0.0, 0.0], "radius_mm": 0.1693},
                         {"kind": "bubble", "center_mm": [0.0, 6.0, 0.0], "radius_mm": 0.2073}],
             "camera": {"shape": [50, 50] if quick else [100, 100], "pixel_mm": 0.3,
                        "acceptance_deg": 1.0, "samples_per_pixel": 32},
             "emitters": {"display": {"distance_mm": 30.0, "pixels": [500, 500],
                                      "pixel_mm": 0.12, "cone_deg": 60.0}}}
    r = sim.render_camera(scene, "display")
    per_row = np.diff(r.transport.indptr)
    lit = per_row[per_row > 0]
    k = int(np.percentile(lit, 99.9))
    p = r.transport.shape[1]
    n_scan = p
    n_mux = mx.s_matrix_order(p)
    # Compressed sensing needs about m = C k log(P/k) measurements (C ~ 2-4).
    m_cs = math.ceil(4 * k * math.log(p / k))
    # Reconstruction: one l1 solve per camera pixel with a fast (Hadamard) operator,
    # ~100 iterations of two O(P log P) transforms each.
    flops = r.transport.shape[0] * 100 * 2 * p * math.log2(p) * (100 * 100 / r.transport.shape[0])
    return [
        "| transport acquisition, display 500×500 | images | at 30 fps | note |",
        "|---|---:|---:|---|",
        f"| single-pixel scan (4.5) | {n_scan:,} | {n_scan / 30 / 60:.0f} min "
        "| thesis: ~140 min |",
        f"| Hadamard S-matrix | {n_mux:,} | {n_mux / 30 / 60:.0f} min | SNR gain ≈ "
        f"{(n_mux + 1) / (2 * math.sqrt(n_mux)):.0f}× for read noise only (shot noise "
        "eats most of it) |",
        f"| compressive (m ≈ 4 k ln(P/k), k = {k} = 99.9th pct. of nnz per row) | {m_cs:,} "
        f"| {m_cs / 30:.0f} s | reconstruction ≈ {flops / 1e12:.0f} Tflop per part "
        "(100×100 camera) |",
        f"| measured sparsity of the render | median {int(np.median(lit))}, max "
        f"{int(lit.max())} entries per row | | |",
    ]


def _bench_scatter_cnr(quick: bool) -> list[str]:
    """CNR of the centre bubbles (6.4.2 table) from the simulated transport matrix."""
    import sim
    from pipeline.metrics import cnr_of_defects

    scene = yaml_scene("bubbles-subpixel")
    scene["camera"] = {"shape": [60, 60], "pixel_mm": 0.3, "acceptance_deg": 1.0,
                       "samples_per_pixel": 64}
    scene["emitters"] = {"display": {"distance_mm": 30.0, "pixels": [64, 64],
                                     "pixel_mm": 60 / 64, "cone_deg": 60.0}}
    r = sim.render_camera(scene, "display")
    rng = np.random.default_rng(0)
    t = r.transport.copy()
    sigma = 0.6  # one demultiplexed entry of a 4095-image S-matrix series (DN)
    t.data = t.data * np.float32(_FULL_DN) + rng.normal(0, sigma, t.data.size).astype(np.float32)
    thr = ltm.noise_threshold(sigma, t.shape[1])
    sc, sw = ltm.scatter_features(t, thr, image_shape=r.image_shape,
                                  emitter_shape=r.emitter_shape, width="chebyshev")
    sw_index = ltm.scatter_width(t, thr, image_shape=r.image_shape)
    area = sim.render_camera({**scene, "emitters": {}}, "area")
    bright = area.image(1.0) * _FULL_DN + _DARK_DN
    bright = bright + rng.normal(0, 1, bright.shape) * _sigma(bright)
    names = [d.name for d in r.truth]
    masks = [d.mask for d in r.truth]
    cols = {}
    for label, img in (("ScatterCount", sc), ("ScatterWidth (Chebyshev)", sw),
                       ("ScatterWidth (Eq. 6.43 index)", sw_index),
                       ("conventional bright field", -bright)):
        cnr = dict(zip(names, cnr_of_defects(img, masks, valid_mask=r.object_mask),
                       strict=True))
        cols[label] = [cnr["r0.5-0"], cnr["r1-0"], cnr["r1.5-0"]]
    thesis = {"ScatterCount": (17.92, 42.37, 68.55), "ScatterWidth (Chebyshev)": (13.82, 16.55,
              19.45), "ScatterWidth (Eq. 6.43 index)": (13.82, 16.55, 19.45),
              "conventional bright field": (9.62, 25.77, 35.00)}
    rows = ["| CNR of the centre bubble | r = 0.5 | r = 1.0 | r = 1.5 | thesis (0.5 / 1.0 / 1.5) |",
            "|---|---:|---:|---:|---:|"]
    for label, v in cols.items():
        th = " / ".join(f"{x:g}" for x in thesis[label])
        rows.append(f"| {label} | {v[0]:.1f} | {v[1]:.1f} | {v[2]:.1f} | {th} |")
    rows.append(f"| (camera 60×60 at 0.3 mm, display 64×64 at 0.94 mm, threshold {thr:.2f} DN "
                f"= {thr / sigma:.1f} σ) | | | | |")
    return rows


def _bench_inverse_lf_devices(quick: bool) -> list[str]:
    """Teach and inspect through LfgClient ↔ LfgSimulator (TCP) and SimCamera."""
    import asyncio

    import sim
    from drivers.lfg import LfgClient
    from sim.devices.camera import SimCamera
    from sim.devices.lfg import LfgSimulator
    from station.inspection.methods import MethodContext, get_method
    from station.inspection.recipes import Recipe

    camera = {"shape": [64, 64], "pixel_mm": 0.4, "acceptance_deg": 1.0, "samples_per_pixel": 16}
    ok = sim.render_camera({**yaml_scene("lens-biconvex-ok"), "camera": camera}, "lfg")
    bad = sim.render_camera({**yaml_scene("lens-biconvex-bubble"), "camera": camera}, "lfg")
    state = {"render": ok}

    async def main():
        lfg_sim = LfgSimulator(display=ok.emitter_shape, lens_grid=(60, 60),
                               lens_pitch_px=10.0775, f_ml_mm=3.0, seed=0)
        url = await lfg_sim.start()
        lfg = LfgClient.from_url(url, timeout_s=5.0, heartbeat_s=0)
        cam = SimCamera(lambda: state["render"], lambda: lfg_sim.display, seed=0)
        try:
            await lfg.connect(timeout_s=5.0)
            await cam.connect(timeout_s=5.0)
            ctx = MethodContext(devices={"lfg": lfg, "camera": cam}, bench=None)
            recipe = Recipe.model_validate({"id": "bench-ilf", "method": "inverse-lf",
                                            "acquisition": {"exposure_us": 8000.0,
                                                            "pixel_mm": 0.4}})
            method = get_method("inverse-lf")

            async def progress(done, total, text):
                return None

            t0 = time.perf_counter()
            taught = await method.teach(ctx, recipe, progress)
            t_teach = time.perf_counter() - t0
            ctx.taught = taught
            state["render"] = bad
            times = []
            for _ in range(10 if quick else 50):
                t0 = time.perf_counter()
                acq = await method.acquire(ctx, recipe)
                method.process(acq, taught, recipe)
                times.append(time.perf_counter() - t0)
            return t_teach, int(taught["teach_images"]), float(np.median(times))
        finally:
            await lfg.close()
            await cam.close()
            await lfg_sim.close()

    t_teach, n_img, t_part = asyncio.run(main())
    return [
        "| through the drivers (TCP generator, simulated 64×64 camera) | ours | thesis |",
        "|---|---:|---:|",
        f"| teach: {n_img} images, decode, light field, reference | {t_teach:.2f} s | — |",
        f"| inspect one part: show field, snap, process | {t_part * 1e3:.1f} ms "
        "| 0.075 s acquisition (Tab. 8.1) |",
    ]


def yaml_scene(name: str) -> dict:
    import yaml

    from station.settings import REPO_ROOT

    return yaml.safe_load((REPO_ROOT / "config" / "scenes" / f"{name}.yaml").read_text())


def run(quick: bool) -> str:
    parts = [
        "### ScatterCount and ScatterWidth (6.4.2)", *_bench_scatter(quick), "",
        "### Coded-series decoding under camera noise (30 % of the pixels straddle two "
        "display pixels; pattern vs complement, validity at 3σ)", *_bench_decoding(quick), "",
        "### ScatterCount / ScatterWidth CNR on the 6.4.2 bubbles (simulated transport)",
        *_bench_scatter_cnr(quick), "",
        "### Inverse light field (7.2.2, Tab. 8.1)", *_bench_inverse_lf(quick), "",
        *_bench_inverse_lf_devices(quick), "",
        "### Is a compressive transport acquisition worth building?",
        *_bench_compressive(quick),
    ]
    return "\n".join(parts)
