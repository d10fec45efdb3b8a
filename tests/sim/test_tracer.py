"""Ray tracer kernels against closed forms: Snell, total internal reflection, energy."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sim
from sim import _tracer
from sim._compile import compile_scene

N_GLASS = 1.5


def _trace(scene, origin, direction, fresnel=False):
    c = compile_scene(sim.load_scene(scene))
    d = np.asarray(direction, float)
    d /= np.linalg.norm(d)
    return _tracer.trace(c.prims, c.feats, c.media, c.terms, c.scratches, c.frame,
                         c.bound_center, float(c.bound_radius), c.prim_defect,
                         *map(float, origin), *d, int(fresnel), np.int64(0))


PLATE = {"object": {"kind": "plate", "width_mm": 20, "height_mm": 20, "thickness_mm": 2,
                    "ior": N_GLASS}}


@pytest.mark.parametrize("theta_deg", [0.0, 10.0, 30.0, 41.0])
def test_snell_at_a_single_flat_surface(theta_deg):
    # ray starts inside the glass and leaves through the back face (z = +1)
    th = math.radians(theta_deg)
    res = _trace(PLATE, (0, 0, 0.5), (math.sin(th), 0, math.cos(th)))
    _, _, oz, dx, dy, dz, power, status, hit, _ = res
    assert status == _tracer.ESCAPED and hit and power == 1.0
    assert oz == pytest.approx(1.0, abs=1e-9)
    assert dx == pytest.approx(N_GLASS * math.sin(th), abs=1e-12)  # n1 sin θ1 = n2 sin θ2
    assert dy == 0.0
    assert dx * dx + dz * dz == pytest.approx(1.0, abs=1e-12)


def test_snell_at_a_single_curved_surface():
    # plano-convex lens, flat face first: the ray meets only the sphere at an angle
    R, h, n = 25.75, 6.0, 1.51509
    lens = {"object": {"kind": "lens", "diameter_mm": 25.4, "center_thickness_mm": 5.34,
                       "front_radius_mm": None, "back_radius_mm": -R, "ior": n}}
    res = _trace(lens, (h, 0, -20), (0, 0, 1))
    theta1 = math.asin(h / R)
    theta2 = math.asin(n * math.sin(theta1))
    assert res[3] / res[5] == pytest.approx(-math.tan(theta2 - theta1), abs=1e-12)


@pytest.mark.parametrize("theta_deg", [50.0, 60.0, 75.0])
def test_total_internal_reflection_is_lossless_and_exits_at_the_side(theta_deg):
    # beyond the critical angle (41.8°) the ray bounces between the faces until it leaves
    # through the side face x = +10, whose normal is x: tangential components scale by n.
    th = math.radians(theta_deg)
    assert N_GLASS * math.sin(th) > 1
    res = _trace(PLATE, (0, 0, 0.0), (math.sin(th), 0, math.cos(th)))
    ox, _, oz, dx, _, dz, power, status, _, _ = res
    assert status == _tracer.ESCAPED and power == 1.0
    assert ox == pytest.approx(10.0, abs=1e-9) and -1 <= oz <= 1
    assert abs(dz) == pytest.approx(N_GLASS * math.cos(th), abs=1e-12)
    assert dx == pytest.approx(math.sqrt(1 - (N_GLASS * math.cos(th)) ** 2), abs=1e-12)


def test_a_ray_trapped_by_total_internal_reflection_is_lost():
    # at 45° the side face sees 45° too: beyond the critical angle on every face
    th = math.radians(45.0)
    res = _trace(PLATE, (0, 0, 0.0), (math.sin(th), 0, math.cos(th)))
    assert res[7] == _tracer.LOST and res[6] == 0.0


def test_fresnel_transmission_only_when_asked():
    res = _trace(PLATE, (0, 0, -5), (0, 0, 1), fresnel=False)
    assert res[6] == 1.0
    res = _trace(PLATE, (0, 0, -5), (0, 0, 1), fresnel=True)
    r = ((N_GLASS - 1) / (N_GLASS + 1)) ** 2
    assert res[6] == pytest.approx((1 - r) ** 2, rel=1e-12)


def test_tilted_plate_shifts_the_ray_by_the_closed_form():
    t, theta = 2.0, math.radians(30)
    scene = {**PLATE, "pose": {"tilt_deg": [0.0, 30.0]}}
    res = _trace(scene, (0, 0, -10), (0, 0, 1))
    # parallel exit, lateral displacement t sin(θ - θt) / cos θt
    tt = math.asin(math.sin(theta) / N_GLASS)
    shift = t * math.sin(theta - tt) / math.cos(tt)
    assert (res[3], res[4], res[5]) == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)
    # the exit point lies on the line displaced by `shift` perpendicular to the ray
    assert abs(res[0]) == pytest.approx(shift, abs=1e-9)


def test_absorbers_opaque_and_beer():
    opaque = {**PLATE, "defects": [{"kind": "absorber", "center_mm": [0, 0, 0],
                                    "radius_mm": 0.5}]}
    assert _trace(opaque, (0, 0, -5), (0, 0, 1))[7] == _tracer.ABSORBED
    beer = {**PLATE, "defects": [{"kind": "absorber", "center_mm": [0, 0, 0],
                                  "radius_mm": 0.5, "absorption_per_mm": 2.0}]}
    res = _trace(beer, (0, 0, -5), (0, 0, 1))
    assert res[7] == _tracer.ESCAPED
    assert res[6] == pytest.approx(math.exp(-2.0 * 1.0), rel=1e-9)  # path 1 mm in the sphere


def test_bubble_refracts_like_an_air_sphere():
    # a ray through an air sphere inside glass is deflected away from the axis of the sphere
    bubble = {**PLATE, "defects": [{"kind": "bubble", "center_mm": [0, 0, 0],
                                    "radius_mm": 0.5}]}
    res = _trace(bubble, (0.2, 0, -5), (0, 0, 1))
    assert res[7] == _tracer.ESCAPED
    assert res[3] > 0.05  # diverging: bent outward
    straight = _trace(bubble, (0.0, 0, -5), (0, 0, 1))
    assert straight[3] == pytest.approx(0.0, abs=1e-12)


def test_energy_is_accounted_for_with_a_wide_detector():
    r = sim.render_scanner({"object": {"kind": "lens"}}, spatial=(24, 24), field_mm=(20, 20),
                           angular=(5, 5), max_angle_deg=60, rays_per_beam=9, cache=False)
    np.testing.assert_allclose(r.intensity, 1.0, atol=1e-6)
    np.testing.assert_allclose(r.deflection_map.sum(axis=(2, 3)), 1.0, atol=1e-5)
    X, Y = np.meshgrid(r.x_mm, r.y_mm)
    rho = np.hypot(X, Y)
    assert r.object_mask[rho < 12.6].all() and not r.object_mask[rho > 12.8].any()
    # a narrow detector loses the strongly deflected rays near the rim, never gains
    narrow = sim.render_scanner({"object": {"kind": "lens"}}, spatial=(24, 24),
                                field_mm=(20, 20), angular=(5, 5), max_angle_deg=5,
                                rays_per_beam=9, cache=False)
    assert (narrow.intensity <= 1 + 1e-6).all() and narrow.intensity.min() < 0.5
