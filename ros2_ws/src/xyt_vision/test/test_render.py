"""The simulated microscope renders the sphere exactly where it is told to."""

import math

import numpy as np
import pytest
from xyt_vision.render import (
    Dust,
    Illumination,
    MicroscopeRenderer,
    Particle,
    SphereOptics,
    disc_pixel_coverage,
)

QUIET = {"photon_noise": False, "read_noise_e": 0.0}


def _supersampled_coverage(dx, dy, radius, n=200):
    s = (np.arange(n) + 0.5) / n - 0.5
    out = np.empty((dy.size, dx.size))
    for i, y in enumerate(dy):
        for j, x in enumerate(dx):
            out[i, j] = np.mean((x + s[None, :]) ** 2 + (y + s[:, None]) ** 2 <= radius**2)
    return out


@pytest.mark.parametrize("radius,cx,cy", [(4.3, 0.37, -0.21), (7.0, 0.0, 0.5), (2.6, -0.49, 0.11)])
def test_pixel_coverage_is_the_exact_area(radius, cx, cy):
    dx = np.arange(-9, 10) - cx
    dy = np.arange(-9, 10) - cy
    cov = disc_pixel_coverage(dx[None, :], dy[:, None], radius)
    assert cov.sum() == pytest.approx(math.pi * radius**2, rel=1e-12)
    ref = _supersampled_coverage(dx, dy, radius)
    assert np.abs(cov - ref).max() < 2.0 / 200  # supersampling's own resolution
    assert cov.min() >= 0.0 and cov.max() <= 1.0


def _grey_centroid(r, u, v):
    w = r.background_mean() - r.render_mean(u, v)
    yy, xx = np.indices(w.shape)
    return (w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()


@pytest.mark.parametrize("blur", [0.0, 1.2, 2.5])
def test_noise_free_frame_is_centred_exactly(blur):
    r = MicroscopeRenderer(illumination=Illumination.uniform(), blur_sigma_px=blur, **QUIET)
    rng = np.random.default_rng(11)
    for _ in range(4):
        u, v = rng.uniform(200, 800), rng.uniform(200, 560)
        cu, cv = _grey_centroid(r, u, v)
        assert abs(cu - u) < 1e-4 and abs(cv - v) < 1e-4


def test_sharp_noise_free_disc_equals_the_analytic_disc():
    optics = SphereOptics(rim=0.2, centre=0.2, spot=0.0)  # uniform disc of transmission 0.2
    r = MicroscopeRenderer(
        illumination=Illumination.uniform(0.8), optics=optics, blur_sigma_px=0.0, **QUIET
    )
    u, v = 511.3, 383.77
    img = r.render_mean(u, v)
    yy, xx = np.indices(img.shape)
    cov = disc_pixel_coverage(xx - u, yy - v, r.radius_px)
    expected = 255.0 * 0.8 * (1.0 - 0.8 * cov)
    assert np.abs(img - expected).max() < 1e-3
    assert r.radius_px == pytest.approx(200.9 / 0.9379 / 2.0)


def test_partially_visible_sphere_is_the_crop_of_a_larger_view():
    small = MicroscopeRenderer(illumination=Illumination.uniform(), **QUIET)
    big = MicroscopeRenderer(
        width=1024 + 400, height=768 + 400, illumination=Illumination.uniform(), **QUIET
    )
    for u, v in [(5.2, 400.4), (1020.7, -30.1), (-90.0, 760.5)]:
        part = small.render_mean(u, v)
        whole = big.render_mean(u + 200, v + 200)[200:968, 200:1224]
        assert np.abs(part - whole).max() < 1e-3
        assert part.min() < 0.9 * part.max()  # some of the sphere is in view


def test_sphere_far_outside_leaves_the_background():
    r = MicroscopeRenderer(**QUIET)
    assert np.array_equal(r.render_mean(-500.0, 3000.0), r.background_mean())
    with pytest.raises(ValueError, match="finite"):
        r.render(math.nan, 1.0)


def test_noise_statistics_follow_photon_and_read_noise():
    r = MicroscopeRenderer(illumination=Illumination.uniform(0.5), seed=3, bit_depth=12)
    img = r.render(-1000.0, -1000.0).astype(np.float64)  # background only
    mean_dn = 0.5 * 4095
    dn_per_e = 4095 / r.full_well_e
    std = math.sqrt(mean_dn * dn_per_e + (r.read_noise_e * dn_per_e) ** 2)
    assert img.mean() == pytest.approx(mean_dn, abs=0.05)
    assert img.std() == pytest.approx(std, rel=0.01)
    # no correlation between neighbouring pixels
    d = img - img.mean()
    assert abs((d[:, 1:] * d[:, :-1]).mean()) < 0.01 * d.var()
    other = r.render(-1000.0, -1000.0).astype(np.float64)
    assert abs(((other - other.mean()) * d).mean()) < 0.01 * d.var()  # frames independent


def test_output_type_and_depth_and_seed():
    a = MicroscopeRenderer(seed=5).render(500.0, 400.0)
    b = MicroscopeRenderer(seed=5).render(500.0, 400.0)
    assert a.dtype == np.uint8 and a.shape == (768, 1024)
    assert np.array_equal(a, b)
    hi = MicroscopeRenderer(bit_depth=12, illumination=Illumination(level=1.0)).render(500.0, 400.0)
    assert hi.dtype == np.uint16 and hi.max() <= 4095


def test_sphere_looks_like_a_glass_sphere():
    """Dark disc, darker rim, bright lensing spot in the middle, bright background."""
    r = MicroscopeRenderer(illumination=Illumination.uniform(), **QUIET)
    img = r.render_mean(500.0, 400.0)
    rad = r.radius_px
    bg = img[400, 100]
    rim = img[400, int(500 + rad - 4)]
    mid = img[400, int(500 + rad / 2)]
    centre = img[400, 500]
    assert rim < mid < centre < bg


def test_dust_and_second_particle_darken_the_background():
    clean = MicroscopeRenderer(**QUIET).background_mean()
    r = MicroscopeRenderer(
        dust=[Dust(100.0, 100.0, 4.0, 0.5)], second_particle=Particle(800, 200), **QUIET
    )
    bg = r.background_mean()
    assert bg[100, 100] == pytest.approx(0.5 * clean[100, 100], rel=0.1)
    assert bg[200, 800 + 100] < 0.2 * clean[200, 800 + 100]  # the particle's rim
    assert bg[600, 300] == pytest.approx(clean[600, 300])


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"blur_sigma_px": -1.0}, "blur_sigma_px"),
        ({"bit_depth": 17}, "bit_depth"),
        ({"scale_m_per_px": 0.0}, "scale_m_per_px"),
        ({"width": 0}, "image size"),
        ({"optics": None, "read_noise_e": -1.0}, "read_noise_e"),
    ],
)
def test_bad_parameters_are_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MicroscopeRenderer(**kwargs)


def test_bad_optics_are_refused():
    with pytest.raises(ValueError, match="spot"):
        SphereOptics(centre=0.8, spot=0.5)
    with pytest.raises(ValueError, match="opacity"):
        Dust(1.0, 1.0, 2.0, opacity=2.0)
