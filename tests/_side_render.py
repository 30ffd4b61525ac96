"""Test images of the three views through the project's exact-area renderer, and the OpenCV
line pipeline used as the baseline.

Side view: a rotated strip (the cylinder's silhouette) whose ends are the thin elliptic caps of a
part tilted out of the image plane (`bulge` = their semi-axis along the axis; 0 = flat ends),
rendered as a polygon by `microvis_rs.render_polygon_image` (exact pixel-area coverage, blur
before integration). Ground truth: the strip's edges and the end faces' centres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import microvis_rs
import numpy as np

CAP_VERTICES = 64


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

    def polygon(self) -> np.ndarray:
        """Vertices (x, y): the long sides and the outer halves of the caps' ellipses."""
        phi = np.linspace(-math.pi / 2, math.pi / 2, CAP_VERTICES)
        centre = np.array([self.cx, self.cy])
        caps = []
        for end in (1, -1):
            along = end * (self.length / 2 + self.bulge * np.cos(phi))
            across = end * self.width / 2 * np.sin(phi)
            caps.append(centre + along[:, None] * self.u + across[:, None] * self.n)
        return np.vstack(caps)


def render_strip(
    shape: tuple[int, int],
    strip: Strip,
    *,
    inside: float = 50.0,
    outside: float = 200.0,
    blur_sigma: float = 1.5,
    noise_sigma: float = 0.0,
    gradient: tuple[float, float] | None = None,
    seed: int = 0,
) -> np.ndarray:
    """The side view as uint8 (defaults: a dark part on a bright background)."""
    h, w = shape
    return microvis_rs.render_polygon_image(
        w,
        h,
        strip.polygon(),
        inside=inside,
        outside=outside,
        blur_sigma=blur_sigma,
        noise_sigma=noise_sigma,
        gradient=gradient,
        seed=seed,
    )


def end_face(shape, xc, yc, a, b, theta, *, blur_sigma=1.2, noise_sigma=2.0, seed=0):
    """A dark end face on a bright background, uint8."""
    h, w = shape
    return microvis_rs.render_ellipse_image(
        w,
        h,
        (xc, yc, a, b, theta),
        inside=50.0,
        outside=200.0,
        blur_sigma=blur_sigma,
        noise_sigma=noise_sigma,
        seed=seed,
    )


def line_crb_end_distance(length: float, contrast: float, noise: float, blur: float) -> float:
    """Cramer-Rao bound of a fitted edge line's distance error at the ends of a segment of
    `length` px: information per unit length I = h^2 / (sigma_n^2 2 sqrt(pi) sigma_e),
    sigma_rho(centre) = 1/sqrt(I L), sigma_alpha = sqrt(12 / (I L^3)), so at +-L/2 the
    distance error has sigma_rho(centre) * sqrt(1 + 3)."""
    sigma_e = math.sqrt(blur**2 + 1 / 12)
    info = contrast**2 / (noise**2 * 2 * math.sqrt(math.pi) * sigma_e)
    return 2.0 / math.sqrt(info * length)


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
