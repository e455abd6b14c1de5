"""find_sphere against the renderer's known truth, and its refusals."""

import numpy as np
import pytest
from xyt_vision.centroid import find_sphere, otsu_threshold
from xyt_vision.render import Dust, Illumination, MicroscopeRenderer, Particle

# Tolerances (refined centre vs truth). Measured at default noise: ~0.005 px rms (2-D);
# the binary centroid is ~0.04 px rms, biased ~0.02 px by the illumination gradient.
REFINED_MAX_ERR_PX = 0.03  # any single frame, any noise level below
REFINED_RMS_PX = 0.015


def _errors(renderer, n, seed, **kw):
    rng = np.random.default_rng(seed)
    refined, binary = [], []
    for _ in range(n):
        u, v = rng.uniform(130, 1024 - 130), rng.uniform(130, 768 - 130)
        d = find_sphere(renderer.render(u, v), **kw)
        assert d.found, d.reason
        assert d.reason == ""
        refined.append((d.u - u, d.v - v))
        binary.append((d.u_binary - u, d.v_binary - v))
    return np.array(refined), np.array(binary)


def _rms(e):
    return float(np.sqrt((e**2).sum(axis=1).mean()))


@pytest.mark.parametrize(
    "full_well_e,blur", [(10000.0, 1.2), (2500.0, 1.2), (40000.0, 0.6), (10000.0, 2.2)]
)
def test_refined_centre_matches_truth_over_random_poses(full_well_e, blur):
    r = MicroscopeRenderer(full_well_e=full_well_e, blur_sigma_px=blur, seed=int(full_well_e))
    refined, binary = _errors(r, 12, seed=int(blur * 10))
    assert np.abs(refined).max() < REFINED_MAX_ERR_PX
    assert _rms(refined) < REFINED_RMS_PX
    assert np.abs(binary).max() < 0.3


def test_refined_is_more_than_three_times_better_than_binary():
    r = MicroscopeRenderer(seed=21)
    refined, binary = _errors(r, 30, seed=22)
    assert _rms(refined) * 3.0 < _rms(binary)
    assert _rms(refined) < 0.05


def test_moments_refinement_also_beats_binary():
    r = MicroscopeRenderer(seed=8)
    refined, binary = _errors(r, 10, seed=9, refine="moments")
    assert _rms(refined) < REFINED_RMS_PX
    assert _rms(refined) * 3.0 < _rms(binary)


def test_no_refinement_gives_the_binary_centroid():
    d = find_sphere(MicroscopeRenderer(seed=1).render(400.3, 300.6), refine="none")
    assert d.found and (d.u, d.v) == (d.u_binary, d.v_binary)


def test_detection_figures():
    r = MicroscopeRenderer(illumination=Illumination.uniform(0.75), seed=4)
    d = find_sphere(r.render(512.0, 384.0))
    assert d.found
    assert d.radius == pytest.approx(r.radius_px, abs=1.0)
    assert d.radius_fit == pytest.approx(r.radius_px, abs=0.2)
    assert 0.85 < d.circularity <= 1.0
    # background 0.75 FS, rim transmission 0.1 -> contrast about 0.75 * 0.9
    assert d.contrast == pytest.approx(0.75 * 0.9, abs=0.05)
    assert d.edge_rms < 0.2
    assert d.blobs == 1


def test_sixteen_bit_data_with_twelve_significant_bits():
    r = MicroscopeRenderer(bit_depth=12, seed=6)
    img = r.render(600.25, 350.75)
    assert img.dtype == np.uint16
    d = find_sphere(img, bit_depth=12)
    assert d.found
    assert abs(d.u - 600.25) < REFINED_MAX_ERR_PX and abs(d.v - 350.75) < REFINED_MAX_ERR_PX
    # the same data read as full 16-bit: contrast is tiny relative to 65535 -> refused
    assert find_sphere(img).reason.startswith("blank image")


def test_full_sixteen_bit():
    img = MicroscopeRenderer(bit_depth=16, seed=6).render(480.5, 390.0)
    d = find_sphere(img)
    assert d.found and abs(d.u - 480.5) < REFINED_MAX_ERR_PX and abs(d.v - 390.0) < 0.03


def test_dust_on_the_outline_is_rejected_by_the_fit():
    dust = [Dust(500 + 107 * np.cos(a), 400 + 107 * np.sin(a), 4.0, 0.6) for a in (0.3, 2.0, 4.0)]
    img = MicroscopeRenderer(dust=dust, seed=2).render(500.0, 400.0)
    d = find_sphere(img)
    assert d.found
    assert abs(d.u - 500.0) < REFINED_MAX_ERR_PX and abs(d.v - 400.0) < REFINED_MAX_ERR_PX


def test_roi_limits_the_search_and_reports_full_image_coordinates():
    r = MicroscopeRenderer(second_particle=Particle(850.0, 200.0), seed=3)
    img = r.render(300.4, 420.6)
    assert find_sphere(img).reason == "2 blobs"
    d = find_sphere(img, roi=(100, 150, 450, 500))
    assert d.found
    assert abs(d.u - 300.4) < REFINED_MAX_ERR_PX and abs(d.v - 420.6) < REFINED_MAX_ERR_PX
    # an ROI whose edge cuts the sphere
    assert find_sphere(img, roi=(300, 150, 400, 500)).reason == "touches border"
    assert find_sphere(img, roi=(0, 0, 0, 0)).reason == "2 blobs"  # all-zero = full image


def test_fixed_threshold():
    img = MicroscopeRenderer(seed=12).render(512.3, 384.1)
    d = find_sphere(img, threshold=0.4)
    assert d.found and d.threshold == pytest.approx(0.4 * 255)
    assert abs(d.u - 512.3) < REFINED_MAX_ERR_PX
    assert find_sphere(img, threshold=0.01).reason == "no sphere"


# -- refusals ----------------------------------------------------------------------------


def test_no_sphere():
    r = MicroscopeRenderer(seed=1)
    d = find_sphere(r.render(-5000.0, -5000.0))
    assert not d.found and d.reason == "no sphere"
    assert np.isnan(d.u)


def test_dust_alone_is_not_a_sphere():
    r = MicroscopeRenderer(dust=[Dust(300.0, 300.0, 6.0, 0.9)], seed=1)
    assert find_sphere(r.render(-5000.0, 0.0)).reason == "no sphere"


def test_two_spheres():
    r = MicroscopeRenderer(second_particle=Particle(200.0, 200.0), seed=1)
    d = find_sphere(r.render(700.0, 500.0))
    assert not d.found and d.reason == "2 blobs" and d.blobs == 2


def test_second_sphere_cut_by_the_border_still_counts():
    r = MicroscopeRenderer(second_particle=Particle(1000.0, 200.0), seed=1)
    assert find_sphere(r.render(400.0, 500.0)).reason == "2 blobs"


@pytest.mark.parametrize("u,v", [(30.0, 400.0), (1000.0, 400.0), (500.0, 0.0), (500.0, 700.0)])
def test_sphere_touching_the_border(u, v):
    d = find_sphere(MicroscopeRenderer(seed=1).render(u, v))
    assert not d.found and d.reason == "touches border"


def test_saturated_image():
    r = MicroscopeRenderer(illumination=Illumination(level=1.0, vignetting=0.0, gradient=(0, 0)))
    img = r.render(500.0, 400.0)
    d = find_sphere(img)
    assert not d.found and d.reason.startswith("saturated")
    assert not find_sphere(np.full((768, 1024), 255, np.uint8)).found


@pytest.mark.parametrize("value", [0, 17, 255])
def test_blank_image(value):
    d = find_sphere(np.full((768, 1024), value, np.uint8), max_saturated_fraction=1.0)
    assert not d.found and d.reason.startswith("blank image")


def test_radius_outside_the_expected_range():
    r = MicroscopeRenderer(sphere_diameter_m=100e-6, seed=1)  # 53 px radius
    d = find_sphere(r.render(500.0, 400.0))
    assert not d.found and d.reason.startswith("radius 53.")
    assert "outside [80, 135]" in d.reason
    assert find_sphere(r.render(500.0, 400.0), min_radius_px=40, max_radius_px=70).found


def test_two_touching_spheres_are_not_one():
    r = MicroscopeRenderer(second_particle=Particle(500.0 + 214.0, 400.0), seed=1)
    d = find_sphere(r.render(500.0, 400.0), max_radius_px=200.0)
    assert not d.found and d.reason.startswith("not round")


def test_bad_arguments_raise():
    img = np.zeros((10, 10), np.uint8)
    with pytest.raises(TypeError, match="uint8 or uint16"):
        find_sphere(img.astype(np.float32))
    with pytest.raises(TypeError, match="2-D"):
        find_sphere(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="threshold"):
        find_sphere(img, threshold="mean")
    with pytest.raises(ValueError, match="threshold"):
        find_sphere(img, threshold=1.5)
    with pytest.raises(ValueError, match="roi"):
        find_sphere(img, roi=(5, 5, 10, 10))
    with pytest.raises(ValueError, match="min_radius_px"):
        find_sphere(img, min_radius_px=50, max_radius_px=40)
    with pytest.raises(ValueError, match="bit_depth"):
        find_sphere(img, bit_depth=12)


def test_otsu_threshold_splits_two_classes():
    hist = np.zeros(256)
    hist[40:60] = 5
    hist[180:200] = 50
    assert 60 <= otsu_threshold(hist) < 180
