"""Find the microsphere in one camera image (paper §III-B) and refine its centre.

No ROS import. Pixel convention: u is the column, v the row, the origin is the centre
of the top-left pixel.

The paper's method: binarise the image, extract the exterior contour of the sphere
(``cv2.findContours`` with ``RETR_EXTERNAL``, so the bright lensing spot inside the
sphere does not matter) and take the centre of the blob. Its moments give
``u_binary, v_binary``.

The refinement (``refine="edge"``, the default, chosen by measurement with
``benchmarks/vision.py``: 0.005 px rms on rendered frames at default noise, against
0.007 px for grey-level moments and 0.045 px for the binary centroid): along ``n_rays`` radial
profiles through the binary centre, each sampled by bilinear interpolation across the
outline, the edge position is the *area* estimate ``r_a + integral (1 - n(r)) dr`` of
the profile, divided by a background plane fitted to the outer plateaus of all rays
(an illumination gradient along a ray would otherwise shift its edge) and normalised
between its inner (rim) and outer (background) plateau levels. It is linear in the
grey levels (no noise bias) and independent of any symmetric blur. A
least-squares circle fit to the edge points, with outlier rays (dust on the outline)
rejected, gives ``u, v``; the rays are re-cast from the fitted centre once.
``refine="moments"`` is the alternative that was measured against it: the grey-level
centroid of ``1 - I / B`` in a disc window, with the background ``B`` a plane fitted
in an annulus outside the sphere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

DEFAULT_MIN_RADIUS_PX = 80.0
DEFAULT_MAX_RADIUS_PX = 135.0
"""Default accepted radius range [px]; the paper's sphere (200.9 µm at 0.9379 µm/px) is 107 px."""

OTSU_MAX_CLASS_RATIO = 0.75
"""With threshold="otsu", the dark class's mean must be below this fraction of the bright's."""

Refinement = Literal["edge", "moments", "none"]


@dataclass(frozen=True)
class SphereDetection:
    """Result of ``find_sphere`` (fields as in xyt_interfaces/msg/Centroid, plus diagnostics)."""

    found: bool
    u: float = math.nan  # [px] refined centre, column
    v: float = math.nan  # [px] refined centre, row
    u_binary: float = math.nan  # [px] binary-blob centroid (paper), column
    v_binary: float = math.nan  # [px] binary-blob centroid (paper), row
    radius: float = math.nan  # [px] radius of the circle of the blob's area
    circularity: float = math.nan  # 4 pi area / perimeter^2 of the exterior contour
    contrast: float = math.nan  # (background - sphere rim) / full scale
    reason: str = ""  # empty when found
    radius_fit: float = math.nan  # [px] radius of the fitted outline (edge refinement)
    edge_rms: float = math.nan  # [px] rms distance of the kept edge points to the circle
    threshold: float = math.nan  # grey level used to binarise
    blobs: int = 0  # dark blobs of plausible size seen

    @classmethod
    def not_found(cls, reason: str, **kw: float) -> SphereDetection:
        """A negative result with its reason."""
        return cls(found=False, reason=reason, **kw)


def full_scale_of(image: np.ndarray, bit_depth: int | None = None) -> float:
    """Full-scale grey level: 2**bit_depth - 1, by default 255 (uint8) or 65535 (uint16)."""
    if image.dtype == np.uint8:
        bits = 8
    elif image.dtype == np.uint16:
        bits = 16
    else:
        raise TypeError(f"image dtype must be uint8 or uint16, got {image.dtype}")
    if bit_depth is None:
        return float(2**bits - 1)
    if not 1 <= int(bit_depth) <= bits:
        raise ValueError(
            f"bit_depth must be in 1..{bits} for {image.dtype} images, got {bit_depth}"
        )
    return float(2 ** int(bit_depth) - 1)


def otsu_threshold(hist: np.ndarray) -> float:
    """Otsu's threshold (the grey level maximising the between-class variance) of a histogram."""
    hist = np.asarray(hist, dtype=np.float64)
    levels = np.arange(hist.size, dtype=np.float64)
    w0 = np.cumsum(hist)
    total = w0[-1]
    if total <= 0:
        raise ValueError("empty histogram")
    m0 = np.cumsum(hist * levels)
    mt = m0[-1]
    w1 = total - w0
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mt * w0 - total * m0) ** 2 / (w0 * w1)
    between[~np.isfinite(between)] = -1.0
    best = between.max()
    # plateau of maxima (empty bins between the classes): take its middle
    idx = np.flatnonzero(between >= best * (1.0 - 1e-12))
    return float(0.5 * (idx[0] + idx[-1]))


def find_sphere(
    image: np.ndarray,
    *,
    threshold: str | float = "otsu",
    roi: tuple[int, int, int, int] | None = None,
    min_radius_px: float = DEFAULT_MIN_RADIUS_PX,
    max_radius_px: float = DEFAULT_MAX_RADIUS_PX,
    min_circularity: float = 0.8,
    min_contrast: float = 0.05,
    max_saturated_fraction: float = 0.02,
    refine: Refinement = "edge",
    bit_depth: int | None = None,
    n_rays: int = 360,
    edge_half_width_px: float = 8.0,
) -> SphereDetection:
    """Find the one dark microsphere in a mono image (paper §III-B) and refine its centre.

    ``image``: 2-D uint8 or uint16 array. ``threshold``: ``"otsu"`` or a fraction of full
    scale in (0, 1); pixels at or below it are the sphere. ``roi``: ``(x_offset,
    y_offset, width, height)`` as in sensor_msgs/RegionOfInterest; results are in full
    image coordinates and "touches border" refers to the ROI's border.
    ``refine``: ``"edge"`` (default), ``"moments"`` or ``"none"`` (u, v = binary centroid).
    ``bit_depth``: significant bits of the data (e.g. 12 for a 12-bit camera delivering
    mono16, LSB-aligned); full scale is ``2**bit_depth - 1``, by default the dtype's.
    Returns ``found=False`` with a reason instead of raising for bad image content;
    raises ``ValueError`` / ``TypeError`` for bad arguments.
    """
    if not isinstance(image, np.ndarray) or image.ndim != 2:
        shape = getattr(image, "shape", None)
        raise TypeError(f"image must be a 2-D numpy array (mono), got shape {shape}")
    fs = full_scale_of(image, bit_depth)
    if not 0.0 < min_radius_px <= max_radius_px:
        raise ValueError(
            f"need 0 < min_radius_px <= max_radius_px, got {min_radius_px}, {max_radius_px}"
        )
    if refine not in ("edge", "moments", "none"):
        raise ValueError(f"refine must be 'edge', 'moments' or 'none', got {refine!r}")
    use_otsu = isinstance(threshold, str)
    if use_otsu:
        if threshold != "otsu":
            raise ValueError(
                f"threshold must be 'otsu' or a fraction of full scale, got {threshold!r}"
            )
    else:
        thr_frac = float(threshold)
        if not 0.0 < thr_frac < 1.0:
            raise ValueError(
                f"threshold must be in (0, 1) (fraction of full scale), got {thr_frac}"
            )
    x0, y0, sub = _apply_roi(image, roi)
    h, w = sub.shape

    # -- image-level checks on a subsampled histogram ------------------------------------
    sample = sub[::2, ::2]
    nbins = 256 if image.dtype == np.uint8 else 65536
    hist = np.bincount(sample.ravel(), minlength=nbins)
    n = sample.size
    saturated = hist[int(fs) :].sum() / n
    if saturated > max_saturated_fraction:
        return SphereDetection.not_found(
            f"saturated ({100 * saturated:.1f}% of pixels at full scale)"
        )
    cdf = np.cumsum(hist)
    lo = int(np.searchsorted(cdf, 0.001 * n))
    hi = int(np.searchsorted(cdf, 0.999 * n))
    if (hi - lo) < min_contrast * fs:
        return SphereDetection.not_found(
            f"blank image (grey levels {lo}..{hi} span less than {min_contrast:.0%} of full scale)"
        )

    # -- binarise -----------------------------------------------------------------------
    if use_otsu:
        thr = otsu_threshold(hist)
        # Otsu always splits something: on a frame without a sphere it splits the vignetted
        # background. A sphere transmits well under half the light, so require the dark
        # class to be clearly darker than the bright one.
        levels = np.arange(hist.size)
        k = int(thr) + 1
        n_dark, n_bright = hist[:k].sum(), hist[k:].sum()
        if n_dark == 0 or n_bright == 0:
            return SphereDetection.not_found("no sphere", threshold=float(thr))
        mean_dark = (hist[:k] * levels[:k]).sum() / n_dark
        mean_bright = (hist[k:] * levels[k:]).sum() / n_bright
        if mean_dark > OTSU_MAX_CLASS_RATIO * mean_bright:
            return SphereDetection.not_found("no sphere", threshold=float(thr))
    else:
        thr = thr_frac * fs
    _, mask = cv2.threshold(sub, thr, 1, cv2.THRESH_BINARY_INV)
    if mask.dtype != np.uint8:
        mask = mask.astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)

    # -- classify blobs -----------------------------------------------------------------
    min_big = 0.5 * min_radius_px  # smaller dark blobs are dust or noise: ignored
    min_points = int(2.0 * math.pi * min_big * 0.7)
    plausible: list[tuple[np.ndarray, float, float]] = []
    at_border: list[float] = []
    other_radii: list[float] = []
    for c in contours:
        if len(c) < min_points:
            continue
        area_poly = abs(cv2.contourArea(c))
        area_px = area_poly + 0.5 * len(c) + 1.0  # Pick's theorem: pixels of the blob
        radius = math.sqrt(area_px / math.pi)
        if radius < min_big:
            continue
        bx, by, bw, bh = cv2.boundingRect(c)
        if bx == 0 or by == 0 or bx + bw == w or by + bh == h:
            at_border.append(radius)
        elif min_radius_px <= radius <= max_radius_px:
            plausible.append((c, area_poly, radius))
        else:
            other_radii.append(radius)
    count = len(plausible) + len(at_border)
    if count >= 2:
        return SphereDetection.not_found(f"{count} blobs", threshold=float(thr), blobs=count)
    if at_border:
        return SphereDetection.not_found(
            "touches border", threshold=float(thr), blobs=1, radius=at_border[0]
        )
    if not plausible:
        if other_radii:
            r_big = max(other_radii)
            return SphereDetection.not_found(
                f"radius {r_big:.1f} px outside [{min_radius_px:g}, {max_radius_px:g}]",
                threshold=float(thr),
                radius=r_big,
            )
        return SphereDetection.not_found("no sphere", threshold=float(thr))
    contour, area_poly, radius = plausible[0]
    m = cv2.moments(contour)
    ub = float(m["m10"] / m["m00"])
    vb = float(m["m01"] / m["m00"])
    perimeter = cv2.arcLength(contour, True)
    circularity = 4.0 * math.pi * area_poly / (perimeter * perimeter)
    common = {
        "u_binary": ub + x0,
        "v_binary": vb + y0,
        "radius": radius,
        "circularity": circularity,
        "threshold": float(thr),
        "blobs": 1,
    }
    if circularity < min_circularity:
        return SphereDetection.not_found(
            f"not round (circularity {circularity:.2f} < {min_circularity:.2f})", **common
        )

    # -- refine -------------------------------------------------------------------------
    if refine == "none":
        contrast = _contrast_from_mask(sub, mask, ub, vb, radius, fs)
        return SphereDetection(True, u=ub + x0, v=vb + y0, contrast=contrast, **common)
    if refine == "moments":
        res = _refine_moments(sub, ub, vb, radius, edge_half_width_px)
        if res is None:
            return SphereDetection.not_found("too close to border for refinement", **common)
        u, v = res
        contrast = _contrast_from_mask(sub, mask, ub, vb, radius, fs)
        if contrast < min_contrast:
            return SphereDetection.not_found(f"low contrast ({contrast:.3f})", **common)
        return SphereDetection(True, u=u + x0, v=v + y0, contrast=contrast, **common)
    fit = _refine_edge(sub, ub, vb, radius, n_rays, edge_half_width_px)
    if isinstance(fit, str):
        return SphereDetection.not_found(fit, **common)
    u, v, r_fit, rms, contrast_dn = fit
    contrast = contrast_dn / fs
    if contrast < min_contrast:
        return SphereDetection.not_found(f"low contrast ({contrast:.3f})", **common)
    return SphereDetection(
        True,
        u=u + x0,
        v=v + y0,
        contrast=contrast,
        radius_fit=r_fit,
        edge_rms=rms,
        **common,
    )


def _apply_roi(
    image: np.ndarray, roi: tuple[int, int, int, int] | None
) -> tuple[int, int, np.ndarray]:
    if roi is None:
        return 0, 0, image
    try:
        x, y, w, h = (int(q) for q in roi)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"roi must be (x_offset, y_offset, width, height), got {roi!r}") from exc
    ih, iw = image.shape
    if w == 0 and h == 0:  # RegionOfInterest convention: all zeros = full image
        return 0, 0, image
    if x < 0 or y < 0 or w <= 0 or h <= 0 or x + w > iw or y + h > ih:
        raise ValueError(f"roi {(x, y, w, h)} is not inside the {iw} x {ih} image")
    return x, y, image[y : y + h, x : x + w]


def _bilinear(img: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``img`` (float) at (xs, ys); caller keeps points inside."""
    x0 = np.floor(xs).astype(np.intp)
    y0 = np.floor(ys).astype(np.intp)
    fx = xs - x0
    fy = ys - y0
    w = img.shape[1]
    flat = img.ravel()
    i00 = y0 * w + x0
    a = flat[i00]
    b = flat[i00 + 1]
    c = flat[i00 + w]
    d = flat[i00 + w + 1]
    top = a + fx * (b - a)
    bot = c + fx * (d - c)
    return top + fy * (bot - top)


def _refine_edge(
    img: np.ndarray,
    u0: float,
    v0: float,
    r0: float,
    n_rays: int,
    half_width: float,
    passes: int = 2,
) -> tuple[float, float, float, float, float] | str:
    """Sub-pixel outline points on radial profiles + robust least-squares circle fit."""
    step = 0.25
    plateau = 2.5  # px at each end of a profile used for its inner / outer level
    h, w = img.shape
    theta = np.arange(n_rays) * (2.0 * math.pi / n_rays)
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    n_s = int(round(2.0 * half_width / step))
    offsets = (np.arange(n_s) + 0.5) * step - half_width  # sample midpoints
    n_plat = max(int(round(plateau / step)), 1)
    # a float copy of the sphere's neighbourhood only
    ext = r0 + half_width + 3.0
    px0 = max(int(math.floor(u0 - ext)), 0)
    py0 = max(int(math.floor(v0 - ext)), 0)
    px1 = min(int(math.ceil(u0 + ext)) + 2, w)
    py1 = min(int(math.ceil(v0 + ext)) + 2, h)
    patch = np.ascontiguousarray(img[py0:py1, px0:px1], dtype=np.float32)
    ph, pw = patch.shape
    uc, vc, rc = u0 - px0, v0 - py0, r0
    result: tuple[float, float, float, float, float] | str = "edge fit failed"
    for _ in range(passes):
        radii = rc + offsets  # (n_s,)
        xs = uc + radii[None, :] * cos_t[:, None]
        ys = vc + radii[None, :] * sin_t[:, None]
        inside = (
            (xs.min(axis=1) >= 0)
            & (ys.min(axis=1) >= 0)
            & (xs.max(axis=1) < pw - 1)
            & (ys.max(axis=1) < ph - 1)
        )
        if inside.sum() < 0.5 * n_rays:
            return "too close to border for refinement"
        xs, ys = xs[inside], ys[inside]
        prof = _bilinear(patch, xs, ys)
        # flat-field: a background plane through the outer plateaus of all rays, so that
        # an illumination gradient along a ray does not shift its edge estimate
        out_x = xs[:, -n_plat:].mean(axis=1) - uc
        out_y = ys[:, -n_plat:].mean(axis=1) - vc
        level_out = prof[:, -n_plat:].mean(axis=1)
        a = np.column_stack([np.ones(out_x.size), out_x, out_y])
        plane, *_ = np.linalg.lstsq(a, level_out, rcond=None)
        bg = plane[0] + plane[1] * (xs - uc) + plane[2] * (ys - vc)
        if not np.all(bg > 0):
            return "edge fit failed (no background around the sphere)"
        contrast = float(np.median(level_out - prof[:, :n_plat].mean(axis=1)))
        prof = prof / bg
        level_in = prof[:, :n_plat].mean(axis=1)
        level_out = prof[:, -n_plat:].mean(axis=1)
        span = level_out - level_in
        good = span > 0.25 * np.median(span)
        if good.sum() < 0.5 * n_rays:
            return "edge fit failed (no clear outline)"
        prof, level_in, span = prof[good], level_in[good], span[good]
        frac_dark = (level_in[:, None] + span[:, None] - prof) / span[:, None]  # 1 - n(r)
        edge = radii[0] - 0.5 * step + step * frac_dark.sum(axis=1)
        ct, st = cos_t[inside][good], sin_t[inside][good]
        # linearised circle fit: edge_k = rho + du cos + dv sin (exact to O(d^2 / R))
        keep = np.ones(edge.size, bool)
        for _it in range(3):
            a = np.column_stack([np.ones(keep.sum()), ct[keep], st[keep]])
            coef, *_ = np.linalg.lstsq(a, edge[keep], rcond=None)
            res = edge - (coef[0] + coef[1] * ct + coef[2] * st)
            mad = 1.4826 * np.median(np.abs(res[keep]))
            new_keep = np.abs(res) <= max(4.0 * mad, 0.05)
            if np.array_equal(new_keep, keep):
                break
            keep = new_keep
        if keep.sum() < 0.5 * n_rays:
            return "edge fit failed (outline too irregular)"
        rms = float(np.sqrt(np.mean(res[keep] ** 2)))
        uc, vc, rc = uc + coef[1], vc + coef[2], coef[0]
        result = (float(uc + px0), float(vc + py0), float(rc), rms, contrast)
    return result


def _refine_moments(
    img: np.ndarray, u0: float, v0: float, r0: float, half_width: float, passes: int = 3
) -> tuple[float, float] | None:
    """Grey-level centroid of 1 - I/B in a disc window; B a plane fitted in an outer annulus."""
    h, w = img.shape
    r_win = r0 + half_width
    r_out = r_win + 6.0
    if u0 - r_out < 0 or v0 - r_out < 0 or u0 + r_out > w - 1 or v0 + r_out > h - 1:
        return None
    uc, vc = u0, v0
    for _ in range(passes):
        c0, c1 = int(math.floor(uc - r_out)), int(math.ceil(uc + r_out)) + 1
        r0_, r1 = int(math.floor(vc - r_out)), int(math.ceil(vc + r_out)) + 1
        c0, r0_ = max(c0, 0), max(r0_, 0)
        c1, r1 = min(c1, w), min(r1, h)
        patch = img[r0_:r1, c0:c1].astype(np.float64)
        dx = np.arange(c0, c1) - uc
        dy = np.arange(r0_, r1) - vc
        d2 = dx[None, :] ** 2 + dy[:, None] ** 2
        ann = (d2 > r_win**2) & (d2 <= r_out**2)
        yy, xx = np.nonzero(ann)
        a = np.column_stack([np.ones(yy.size), dx[xx], dy[yy]])
        coef, *_ = np.linalg.lstsq(a, patch[yy, xx], rcond=None)
        bg = coef[0] + coef[1] * dx[None, :] + coef[2] * dy[:, None]
        wgt = np.where(d2 <= r_win**2, 1.0 - patch / bg, 0.0)
        s = wgt.sum()
        if s <= 0:
            return None
        uc = uc + float((wgt * dx[None, :]).sum() / s)
        vc = vc + float((wgt * dy[:, None]).sum() / s)
    return uc, vc


def _contrast_from_mask(
    img: np.ndarray, mask: np.ndarray, u: float, v: float, r: float, fs: float
) -> float:
    """(median background just outside - median sphere just inside the outline) / full scale."""
    h, w = img.shape
    ext = int(r + 12)
    c0, c1 = max(int(u) - ext, 0), min(int(u) + ext + 1, w)
    r0, r1 = max(int(v) - ext, 0), min(int(v) + ext + 1, h)
    patch = img[r0:r1, c0:c1].astype(np.float64)
    d = np.hypot(np.arange(c0, c1)[None, :] - u, np.arange(r0, r1)[:, None] - v)
    outside = patch[(d > r + 5) & (d <= r + 10)]
    inside = patch[(d > r - 10) & (d <= r - 5)]
    if outside.size == 0 or inside.size == 0:
        return math.nan
    return float((np.median(outside) - np.median(inside)) / fs)
