"""The simulated bright-field microscope: a glass microsphere over an uneven background.

No ROS import. Pixel convention (as everywhere in xyt_vision): u is the column, v the
row, the origin is the centre of the top-left pixel; pixel (row i, column j) covers
[j - 0.5, j + 0.5] x [i - 0.5, i + 0.5].

Optical model (plausible, not a wave-optics simulation)
-------------------------------------------------------
A glass sphere in transmitted bright-field light refracts most rays near its rim out
of the objective's aperture and focuses the central rays (a ball lens). It images as
a dark disc with a darker rim and a bright spot at its centre. Inside the disc, at
normalised radius rho = r / R, the transmission is

    T(rho) = rim + (centre - rim) * (1 - rho^2)^1.5 + spot * exp(-rho^2 / (2 spot_width^2))

(``SphereOptics``); T = 1 outside. The rim term makes T continuous at rho = 1 apart
from the step to 1, which is the sphere's outline. The scene is
``background(x) * T(x - c)``, where ``background`` is the illumination (a level with
vignetting and a linear gradient) times the transmission of dust specks and of an
optional second, static particle. The camera sees the scene convolved with a
Gaussian point spread function, integrated over each pixel, with photon (shot) noise,
read noise and rounding to ``bit_depth`` bits.

Exactness: the step of the disc is integrated over each pixel analytically (the exact
area of the pixel square inside the circle), the smooth part is sampled at pixel
centres, and blur is a discrete Gaussian. For a uniform background the grey-level
centroid of a noise-free frame is the true centre to ~1e-5 px (see the tests).

Speed: the background (illumination, dust, particle, blur, its noise standard
deviation) is computed once; each frame computes only the sphere's patch
(about (2R + 6 sigma)^2 pixels) and takes its noise from a pre-drawn pool of standard
normal numbers at a random offset (so the noise within a frame is independent
between pixels; frames reuse the pool at independent random offsets). Rendering is
linear: blur(bg * T) = blur(bg) + blur(bg * (T - 1)), and bg * (T - 1) vanishes
outside the sphere, so blurring the patch alone is exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

PAPER_SPHERE_DIAMETER_M = 200.9e-6
"""Diameter of the reference glass microsphere (paper §IV)."""
PAPER_SCALE_M_PER_PX = 0.9379e-6
"""Scale factor lambda (paper §III-A, eq. 7)."""
IMAGE_WIDTH = 1024
IMAGE_HEIGHT = 768


@dataclass(frozen=True)
class SphereOptics:
    """Transmission profile of the glass sphere (fractions of the local background)."""

    rim: float = 0.10
    centre: float = 0.40
    spot: float = 0.35
    spot_width: float = 0.08  # of the radius (Gaussian sigma of the lensing spot)

    def __post_init__(self) -> None:
        for name in ("rim", "centre", "spot"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"SphereOptics.{name} must be in [0, 1], got {value}")
        if not 0.0 < self.spot_width <= 0.5:
            raise ValueError(f"SphereOptics.spot_width must be in (0, 0.5], got {self.spot_width}")
        if self.rim + (self.centre - self.rim) + self.spot > 1.0 + 1e-12:
            raise ValueError(
                f"SphereOptics: centre + spot = {self.centre + self.spot} exceeds 1 "
                "(a passive sphere cannot be brighter than the background)"
            )

    def interior(self, rho2: np.ndarray) -> np.ndarray:
        """T(rho) - rim for rho^2 = (r/R)^2, zero for rho >= 1 (the smooth part of T)."""
        one_minus = np.clip(1.0 - rho2, 0.0, None)
        out = (self.centre - self.rim) * one_minus * np.sqrt(one_minus)
        if self.spot > 0.0:
            spot = self.spot * np.exp(rho2 * (-0.5 / self.spot_width**2))
            out += np.where(rho2 < 1.0, spot, 0.0)
        return out


@dataclass(frozen=True)
class Illumination:
    """Uneven bright-field illumination, as a fraction of full scale.

    ``level`` at the image centre; ``vignetting`` is the fractional fall-off at the
    image corners (quadratic in the distance from the centre); ``gradient`` the
    fractional change from the left to the right edge (first) and from the top to the
    bottom edge (second).
    """

    level: float = 0.75
    vignetting: float = 0.12
    gradient: tuple[float, float] = (0.06, -0.04)

    def __post_init__(self) -> None:
        if not 0.0 < self.level <= 1.0:
            raise ValueError(f"Illumination.level must be in (0, 1], got {self.level}")
        if not 0.0 <= self.vignetting < 1.0:
            raise ValueError(f"Illumination.vignetting must be in [0, 1), got {self.vignetting}")

    @classmethod
    def uniform(cls, level: float = 0.75) -> Illumination:
        """Flat illumination (for exactness tests)."""
        return cls(level=level, vignetting=0.0, gradient=(0.0, 0.0))

    def field(self, u: np.ndarray, v: np.ndarray, width: int, height: int) -> np.ndarray:
        """Illumination at pixel coordinates (u, v) (broadcast), fraction of full scale."""
        cu, cv_ = (width - 1) / 2.0, (height - 1) / 2.0
        corner2 = cu**2 + cv_**2
        r2 = ((u - cu) ** 2 + (v - cv_) ** 2) / corner2
        gx, gy = self.gradient
        return (
            self.level
            * (1.0 - self.vignetting * r2)
            * (1.0 + gx * (u - cu) / width + gy * (v - cv_) / height)
        )


@dataclass(frozen=True)
class Dust:
    """A dark speck on the slide or optics: soft disc of ``radius_px`` absorbing ``opacity``."""

    u: float
    v: float
    radius_px: float = 3.0
    opacity: float = 0.5

    def __post_init__(self) -> None:
        if self.radius_px <= 0.0:
            raise ValueError(f"Dust.radius_px must be > 0, got {self.radius_px}")
        if not 0.0 <= self.opacity <= 1.0:
            raise ValueError(f"Dust.opacity must be in [0, 1], got {self.opacity}")


@dataclass(frozen=True)
class Particle:
    """A second, static glass sphere in the field of view (centre in px, diameter in m)."""

    u: float
    v: float
    diameter_m: float = PAPER_SPHERE_DIAMETER_M


def disc_pixel_coverage(dx: np.ndarray, dy: np.ndarray, radius: float) -> np.ndarray:
    """Exact area of each unit pixel square centred at (dx, dy) inside a circle of ``radius``.

    The circle is centred at the origin. Computed as the inclusion-exclusion of the
    disc's area below and left of the four corners (closed form).
    """
    dx = np.asarray(dx, dtype=np.float64)
    dy = np.asarray(dy, dtype=np.float64)
    r = float(radius)
    area = (
        _quadrant_area(dx + 0.5, dy + 0.5, r)
        - _quadrant_area(dx - 0.5, dy + 0.5, r)
        - _quadrant_area(dx + 0.5, dy - 0.5, r)
        + _quadrant_area(dx - 0.5, dy - 0.5, r)
    )
    return np.clip(area, 0.0, 1.0)  # round-off only


def _half_chord_integral(a: np.ndarray, r: float) -> np.ndarray:
    """Antiderivative H(a) = integral of sqrt(r^2 - t^2) dt, for |a| <= r."""
    a = np.clip(a, -r, r)
    return 0.5 * (a * np.sqrt(np.maximum(r * r - a * a, 0.0)) + r * r * np.arcsin(a / r))


def _quadrant_area(x: np.ndarray, y: np.ndarray, r: float) -> np.ndarray:
    """Area of {X <= x, Y <= y, X^2 + Y^2 <= r^2}."""
    a = np.clip(x, -r, r)
    h_lo = -0.25 * math.pi * r * r  # H(-r)
    full = _half_chord_integral(a, r) - h_lo  # integral of h(t) over [-r, a]
    b = np.minimum(np.abs(y), r)
    s = np.sqrt(np.maximum(r * r - b * b, 0.0))  # where h(t) = b
    # integral over [-r, a] of min(b, h(t)): h outside |t| <= s, b inside
    m = (
        _half_chord_integral(np.minimum(a, -s), r)
        - h_lo
        + b * (np.clip(a, -s, s) + s)
        + _half_chord_integral(np.maximum(a, s), r)
        - _half_chord_integral(s, r)
    )
    return full + np.sign(y) * m


@dataclass
class _Frame:
    """Per-renderer precomputed state."""

    margin: int
    bg_raw: np.ndarray  # canvas (H + 2m, W + 2m): illumination * dust * particle, fraction FS
    bg_mean: np.ndarray  # image (H, W), float32, DN, blurred
    bg_std: np.ndarray  # image (H, W), float32, DN
    pool: np.ndarray  # float32 standard normal numbers


class MicroscopeRenderer:
    """Renders the microscope image of the sphere at a sub-pixel centre (u, v)."""

    def __init__(
        self,
        width: int = IMAGE_WIDTH,
        height: int = IMAGE_HEIGHT,
        sphere_diameter_m: float = PAPER_SPHERE_DIAMETER_M,
        scale_m_per_px: float = PAPER_SCALE_M_PER_PX,
        blur_sigma_px: float = 1.2,
        illumination: Illumination | None = None,
        optics: SphereOptics | None = None,
        photon_noise: bool = True,
        full_well_e: float = 10000.0,
        read_noise_e: float = 12.0,
        bit_depth: int = 8,
        dust: Sequence[Dust] = (),
        second_particle: Particle | None = None,
        seed: int | None = 0,
        noise_pool_frames: float = 4.0,
    ) -> None:
        if width < 1 or height < 1:
            raise ValueError(f"image size must be positive, got {width} x {height}")
        if sphere_diameter_m <= 0.0:
            raise ValueError(f"sphere_diameter_m must be > 0, got {sphere_diameter_m}")
        if scale_m_per_px <= 0.0:
            raise ValueError(f"scale_m_per_px must be > 0, got {scale_m_per_px}")
        if blur_sigma_px < 0.0:
            raise ValueError(f"blur_sigma_px must be >= 0, got {blur_sigma_px}")
        if full_well_e <= 0.0:
            raise ValueError(f"full_well_e must be > 0, got {full_well_e}")
        if read_noise_e < 0.0:
            raise ValueError(f"read_noise_e must be >= 0, got {read_noise_e}")
        if not 1 <= bit_depth <= 16:
            raise ValueError(f"bit_depth must be in 1..16, got {bit_depth}")
        self.width = int(width)
        self.height = int(height)
        self.sphere_diameter_m = float(sphere_diameter_m)
        self.scale_m_per_px = float(scale_m_per_px)
        self.blur_sigma_px = float(blur_sigma_px)
        self.illumination = illumination if illumination is not None else Illumination()
        self.optics = optics if optics is not None else SphereOptics()
        self.photon_noise = bool(photon_noise)
        self.full_well_e = float(full_well_e)
        self.read_noise_e = float(read_noise_e)
        self.bit_depth = int(bit_depth)
        self.dust = tuple(dust)
        self.second_particle = second_particle
        self.full_scale = float(2**self.bit_depth - 1)
        self.dtype = np.uint8 if self.bit_depth <= 8 else np.uint16
        self._rng = np.random.default_rng(seed)
        self._kernel_half = int(math.ceil(4.0 * self.blur_sigma_px)) if blur_sigma_px > 0 else 0
        self._noise_pool_frames = float(noise_pool_frames)
        self._state = self._precompute()

    # -- public -----------------------------------------------------------------------

    @property
    def radius_px(self) -> float:
        """Radius of the sphere's image [px]."""
        return 0.5 * self.sphere_diameter_m / self.scale_m_per_px

    @property
    def noisy(self) -> bool:
        """True when frames carry photon or read noise."""
        return self.photon_noise or self.read_noise_e > 0.0

    def render(self, u: float, v: float) -> np.ndarray:
        """One camera frame (uint8, or uint16 above 8 bits) with the sphere centred at (u, v)."""
        st = self._state
        delta, (r0, r1, c0, c1) = self._sphere_delta(u, v)
        if self.noisy:
            n = self.width * self.height
            off = int(self._rng.integers(0, st.pool.size - n + 1))
            noise = st.pool[off : off + n].reshape(self.height, self.width)
            scaled = cv2.multiply(st.bg_std, noise)
            if delta is not None:
                mean_p = st.bg_mean[r0:r1, c0:c1] + delta
                std_p = self._noise_std(mean_p)
                scaled[r0:r1, c0:c1] = delta + std_p * noise[r0:r1, c0:c1]
        else:
            scaled = np.zeros((self.height, self.width), np.float32)
            if delta is not None:
                scaled[r0:r1, c0:c1] = delta
        depth = cv2.CV_8U if self.dtype == np.uint8 else cv2.CV_16U
        out = cv2.add(st.bg_mean, scaled, dtype=depth)  # rounds and saturates
        if self.bit_depth not in (8, 16):
            np.minimum(out, self.dtype(self.full_scale), out=out)
        return out

    def render_mean(self, u: float, v: float) -> np.ndarray:
        """Noise-free expected frame in DN (float64, not rounded) with the sphere at (u, v)."""
        st = self._state
        out = st.bg_mean.astype(np.float64)
        delta, (r0, r1, c0, c1) = self._sphere_delta(u, v, dtype=np.float64)
        if delta is not None:
            out[r0:r1, c0:c1] += delta
        return out

    def background_mean(self) -> np.ndarray:
        """Noise-free expected frame without the moving sphere, in DN (float64)."""
        return self._state.bg_mean.astype(np.float64)

    # -- internals --------------------------------------------------------------------

    def _noise_std(self, mean_dn: np.ndarray) -> np.ndarray:
        dn_per_e = self.full_scale / self.full_well_e
        var = np.full_like(mean_dn, (self.read_noise_e * dn_per_e) ** 2)
        if self.photon_noise:
            var = var + np.maximum(mean_dn, 0.0) * dn_per_e
        return np.sqrt(var).astype(mean_dn.dtype, copy=False)

    def _precompute(self) -> _Frame:
        margin = self._kernel_half + 2
        ch, cw = self.height + 2 * margin, self.width + 2 * margin
        uu = np.arange(cw, dtype=np.float64) - margin
        vv = np.arange(ch, dtype=np.float64) - margin
        bg = self.illumination.field(uu[None, :], vv[:, None], self.width, self.height)
        for speck in self.dust:
            self._apply_dust(bg, speck, margin)
        if self.second_particle is not None:
            p = self.second_particle
            pr = 0.5 * p.diameter_m / self.scale_m_per_px
            t, (r0, r1, c0, c1) = self._transmission_patch(p.u, p.v, pr, margin, ch, cw)
            if t is not None:
                bg[r0:r1, c0:c1] *= t
        bg_blur = self._blur(bg)
        bg_mean = (bg_blur[margin : margin + self.height, margin : margin + self.width]).astype(
            np.float32
        ) * np.float32(self.full_scale)
        bg_std = self._noise_std(bg_mean)
        pool = np.empty(0, np.float32)
        if self.noisy:
            n = int(self._noise_pool_frames * self.width * self.height) + self.width * self.height
            pool = self._rng.standard_normal(n, dtype=np.float32)
        return _Frame(margin, bg.astype(np.float32), bg_mean, bg_std, pool)

    def _blur(self, img: np.ndarray) -> np.ndarray:
        if self._kernel_half == 0:
            return img
        k = 2 * self._kernel_half + 1
        return cv2.GaussianBlur(
            img,
            (k, k),
            self.blur_sigma_px,
            sigmaY=self.blur_sigma_px,
            borderType=cv2.BORDER_CONSTANT,
        )

    @staticmethod
    def _apply_dust(bg: np.ndarray, speck: Dust, margin: int) -> None:
        ext = int(math.ceil(3.0 * speck.radius_px)) + 1
        cu, cv_ = speck.u + margin, speck.v + margin
        c0, c1 = max(int(cu) - ext, 0), min(int(cu) + ext + 1, bg.shape[1])
        r0, r1 = max(int(cv_) - ext, 0), min(int(cv_) + ext + 1, bg.shape[0])
        if c0 >= c1 or r0 >= r1:
            return
        dx = np.arange(c0, c1) - cu
        dy = np.arange(r0, r1) - cv_
        rho2 = (dx[None, :] ** 2 + dy[:, None] ** 2) / speck.radius_px**2
        bg[r0:r1, c0:c1] *= 1.0 - speck.opacity * np.exp(-0.6931 * rho2**2)

    def _transmission_patch(
        self, u: float, v: float, radius: float, margin: int, ch: int, cw: int
    ) -> tuple[np.ndarray | None, tuple[int, int, int, int]]:
        """T(x - c) on the canvas patch around (u, v); None when the patch is off-canvas."""
        cu, cv_ = u + margin, v + margin
        ext = radius + 1.0
        c0, c1 = max(int(math.floor(cu - ext)), 0), min(int(math.ceil(cu + ext)) + 1, cw)
        r0, r1 = max(int(math.floor(cv_ - ext)), 0), min(int(math.ceil(cv_ + ext)) + 1, ch)
        if c0 >= c1 or r0 >= r1:
            return None, (0, 0, 0, 0)
        dx = np.arange(c0, c1, dtype=np.float64) - cu
        dy = np.arange(r0, r1, dtype=np.float64) - cv_
        t_minus_1 = self._t_minus_one(dx, dy, radius)
        return 1.0 + t_minus_1, (r0, r1, c0, c1)

    def _t_minus_one(self, dx: np.ndarray, dy: np.ndarray, radius: float) -> np.ndarray:
        """Pixel-integrated (T - 1) on the grid dx (columns) x dy (rows) around the centre."""
        r2 = dx[None, :] ** 2 + dy[:, None] ** 2
        inner = radius - 0.7072
        outer = radius + 0.7072
        cov = (r2 < inner * inner).astype(np.float64)
        band = (r2 >= max(inner, 0.0) ** 2) & (r2 <= outer * outer)
        rows, cols = np.nonzero(band)
        if rows.size:
            cov[rows, cols] = disc_pixel_coverage(dx[cols], dy[rows], radius)
        smooth = self.optics.interior(r2 / (radius * radius))
        return (self.optics.rim - 1.0) * cov + smooth

    def _sphere_delta(
        self, u: float, v: float, dtype: type = np.float32
    ) -> tuple[np.ndarray | None, tuple[int, int, int, int]]:
        """blur(bg * (T - 1)) in DN on the image patch it touches, and that patch."""
        u, v = float(u), float(v)
        if not (math.isfinite(u) and math.isfinite(v)):
            raise ValueError(f"sphere centre must be finite, got ({u}, {v})")
        st = self._state
        m = st.margin
        ch, cw = st.bg_raw.shape
        radius = self.radius_px
        ext = radius + self._kernel_half + 2.0
        cu, cv_ = u + m, v + m
        c0, c1 = max(int(math.floor(cu - ext)), 0), min(int(math.ceil(cu + ext)) + 1, cw)
        r0, r1 = max(int(math.floor(cv_ - ext)), 0), min(int(math.ceil(cv_ + ext)) + 1, ch)
        if c0 >= c1 or r0 >= r1:
            return None, (0, 0, 0, 0)
        dx = np.arange(c0, c1, dtype=np.float64) - cu
        dy = np.arange(r0, r1, dtype=np.float64) - cv_
        patch = self._t_minus_one(dx, dy, radius)
        patch *= st.bg_raw[r0:r1, c0:c1]
        patch = self._blur(patch) * self.full_scale
        # crop to the image
        ir0, ir1 = max(r0 - m, 0), min(r1 - m, self.height)
        ic0, ic1 = max(c0 - m, 0), min(c1 - m, self.width)
        if ir0 >= ir1 or ic0 >= ic1:
            return None, (0, 0, 0, 0)
        sub = patch[ir0 + m - r0 : ir1 + m - r0, ic0 + m - c0 : ic1 + m - c0]
        return sub.astype(dtype), (ir0, ir1, ic0, ic1)
