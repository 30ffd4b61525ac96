"""Test images of the three views, and the OpenCV line pipeline used as the baseline.

Side view: a rotated strip (the cylinder's silhouette) with exact area coverage.

Each pixel is split into 4 x 4 sub-pixels whose coverage by the strip is the exact area of the
sub-pixel square on the inside of each of the four edges (closed form for a half-plane; at the
four corners, where two edges cross one sub-pixel, the product of the two). The Gaussian blur is
applied on the sub-pixel grid, before the 4 x 4 binning, so pixel values are area integrals of
the blurred scene. Ground truth: the strip's edges and end centres. End faces (`end_face`) are
8x supersampled fills, good enough where the ellipse itself is not what is checked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

SUB = 4


@dataclass(frozen=True)
class Strip:
    cx: float
    cy: float
    angle: float  # of the axis, from +x towards +y, rad
    length: float
    width: float
    bulge: float = 0.0  # semi-axis along the axis of the end faces' thin elliptic caps

    @property
    def u(self) -> np.ndarray:
        return np.array([math.cos(self.angle), math.sin(self.angle)])

    @property
    def n(self) -> np.ndarray:
        return np.array([-math.sin(self.angle), math.cos(self.angle)])

    def side_segment(self, side: int) -> tuple[np.ndarray, np.ndarray]:
        """End points of the long edge on side -1 or +1 of the axis."""
        c = np.array([self.cx, self.cy]) + side * self.width / 2 * self.n
        return c - self.length / 2 * self.u, c + self.length / 2 * self.u

    def end_centre(self, end: int) -> np.ndarray:
        """Centre of the end face's image at -1 (first along +u) or +1: the centre of the cap's
        ellipse, i.e. of the end edge when flat."""
        return np.array([self.cx, self.cy]) + end * self.length / 2 * self.u


def _half_plane_coverage(s: np.ndarray, nx: float, ny: float, size: float) -> np.ndarray:
    """Area fraction of a square of side `size` whose centre is at signed distance `s` inside
    the half-plane with unit normal (nx, ny)."""
    a, b = sorted((abs(nx) * size, abs(ny) * size))
    out = np.empty_like(s)
    inner = np.abs(s) <= (b - a) / 2
    out[inner] = 0.5 + s[inner] / b if b > 0 else 0.5
    corner = ~inner
    t = np.clip((a + b) / 2 - np.abs(s[corner]), 0.0, None)
    small = t * t / (2 * a * b) if a > 0 else np.zeros_like(t)
    out[corner] = np.where(s[corner] > 0, 1.0 - small, small)
    return out


def render_strip(
    shape: tuple[int, int],
    strip: Strip,
    *,
    inside: float = 50.0,
    outside: float = 200.0,
    blur_sigma: float = 1.5,
    gradient: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """The noise-free image as float64 grey levels (see `quantise` for noise and uint8)."""
    h, w = shape
    step = 1.0 / SUB
    xs = (np.arange(w * SUB) + 0.5) * step - 0.5
    ys = (np.arange(h * SUB) + 0.5) * step - 0.5
    x, y = np.meshgrid(xs.astype(np.float32), ys.astype(np.float32))
    dx, dy = x - strip.cx, y - strip.cy
    t = dx * strip.u[0] + dy * strip.u[1]
    v = dx * strip.n[0] + dy * strip.n[1]
    cover = np.ones_like(x)
    # Four half-planes: |t| <= length/2 (+ the caps' thin ellipses), |v| <= width/2; distances
    # measured inwards. A cap's slope is small, so its distance is taken along the axis.
    cap = strip.bulge * np.sqrt(np.clip(1.0 - (2.0 * v / strip.width) ** 2, 0.0, None))
    for dist, normal in (
        (strip.length / 2 + cap - t, -strip.u),
        (strip.length / 2 + cap + t, strip.u),
        (strip.width / 2 - v, -strip.n),
        (strip.width / 2 + v, strip.n),
    ):
        near = np.abs(dist) < step
        cover[dist <= -step] = 0.0
        cover[near] *= _half_plane_coverage(dist[near], normal[0], normal[1], step)
    if blur_sigma > 0:
        cover = cv2.GaussianBlur(cover, (0, 0), blur_sigma * SUB, borderType=cv2.BORDER_REPLICATE)
    pixels = cover.reshape(h, SUB, w, SUB).mean(axis=(1, 3))
    img = outside + (inside - outside) * pixels
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    return img + gradient[0] * (cols - w / 2) + gradient[1] * (rows - h / 2)


def quantise(img: np.ndarray, noise_sigma: float = 0.0, seed: int = 0) -> np.ndarray:
    """Adds Gaussian noise and rounds to uint8."""
    if noise_sigma > 0:
        img = img + np.random.default_rng(seed).normal(0.0, noise_sigma, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def line_crb_end_distance(length: float, contrast: float, noise: float, blur: float) -> float:
    """Cramer-Rao bound of a fitted edge line's distance error at the ends of a segment of
    `length` px: information per unit length I = h^2 / (sigma_n^2 2 sqrt(pi) sigma_e),
    sigma_rho(centre) = 1/sqrt(I L), sigma_alpha = sqrt(12 / (I L^3)), so at +-L/2 the
    distance error has sigma_rho(centre) * sqrt(1 + 3)."""
    sigma_e = math.sqrt(blur**2 + 1 / 12)
    info = contrast**2 / (noise**2 * 2 * math.sqrt(math.pi) * sigma_e)
    return 2.0 / math.sqrt(info * length)


def end_face(shape, xc, yc, a, b, theta, *, blur_sigma=1.2, noise_sigma=2.0, seed=0):
    """A dark end face on a bright background: 8x supersampled fill, area binning, blur, noise."""
    ss = 8
    big = np.full((shape[0] * ss, shape[1] * ss), 200, np.uint8)
    centre = (round((xc + 0.5) * ss - 0.5), round((yc + 0.5) * ss - 0.5))
    cv2.ellipse(big, centre, (round(a * ss), round(b * ss)), math.degrees(theta), 0, 360, 50, -1)
    img = cv2.resize(big.astype(np.float32), shape[::-1], interpolation=cv2.INTER_AREA)
    return quantise(cv2.GaussianBlur(img, (0, 0), blur_sigma).astype(np.float64), noise_sigma, seed)


def opencv_lines(img):
    """The user's pipeline for the two silhouette lines of a dark part: Otsu threshold,
    findContours, the two long sides of minAreaRect, fitLine(DIST_L2); as Hesse (rho, alpha)
    pairs ordered by rho."""
    _, mask = cv2.threshold(img, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    (cx, cy), (rw, rh), angle = cv2.minAreaRect(pts.astype(np.float32))
    theta = math.radians(angle) if rw >= rh else math.radians(angle + 90)
    length = max(rw, rh)
    u = np.array([math.cos(theta), math.sin(theta)])
    n = np.array([-u[1], u[0]])
    t, v = (pts - (cx, cy)) @ u, (pts - (cx, cy)) @ n
    lines = []
    for side in (-1, 1):
        sel = (np.abs(t) < length / 2 - 5) & (side * v > 0)
        vx, vy, x0, y0 = cv2.fitLine(pts[sel].astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
        rho, alpha = -vy * x0 + vx * y0, math.atan2(vx, -vy)
        if rho < 0:
            rho, alpha = -rho, math.atan2(-vx, vy)
        lines.append((float(rho), float(alpha)))
    return sorted(lines)
