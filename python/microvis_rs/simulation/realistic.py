"""What a real microscope adds to the simulated images (the ``realistic`` scene preset).

Each effect is a :class:`~microvis_rs.simulation.scene.Scene` field, off by default (today's clean
scene); :data:`REALISTIC` turns them all on at values typical of a machined micro-cylinder under
coaxial light. Edges are painted as exact shapes (chamfer ring, dust grains on the part, the
holder's jaw); smooth fields and sensor defects are applied by the native renderer
(``render_realistic``):

* end faces: concentric turning marks (``machining_marks`` at ``machining_pitch_mm``), a
  low-frequency reflectance variation (``face_mottle``) and a specular highlight
  (``specular_highlight``, relative to the face contrast; it saturates the sensor);
* rim chamfer (``chamfer_mm`` wide, at ``chamfer_reflectance`` of the face contrast): the end-face
  ellipse the microscopes see, and :meth:`Scene.ground_truth` reports, is the flat face inside it;
* ``illumination_gradient`` and ``vignetting``;
* dust: ``sensor_dust`` out-of-focus shadows fixed on each sensor, ``part_dust`` dark grains on
  each end face that move with the part (seeded by ``dust_seed``);
* ``occlusion_fraction`` of each end-face rim hidden by the holder's jaw, centred at
  ``occlusion_angle_deg`` (in the face, from the part's +X axis);
* defocus: each microscope's blur grows with the distance of the feature from its focal plane
  (``Microscope.blur_sigma``, 0.43 mm depth of field for microscopes 1 and 3); the
  ``focus_offset_mm`` key moves the focal planes;
* sensor: ``hot_pixel_fraction`` stuck at full scale, saturation at full scale, 8- or 12-bit
  output (``bits``). Motion blur during the exposure comes from the camera timing model.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .scene import Scene

#: The ``realistic`` preset: scene keys -> values (see the module documentation).
REALISTIC: dict[str, Any] = {
    "machining_marks": 0.06,
    "machining_pitch_mm": 0.01,
    "face_mottle": 0.08,
    "specular_highlight": 0.6,
    "chamfer_mm": 0.01,
    "chamfer_reflectance": 0.15,
    "illumination_gradient": [0.15, -0.1],
    "vignetting": 0.3,
    "sensor_dust": 6,
    "part_dust": 5,
    "occlusion_fraction": 0.15,
    "hot_pixel_fraction": 2e-4,
    "focus_offset_mm": [0.05, 0.0, -0.05],
}

#: Where the highlight sits on the face (face-normalised units, rim at radius 1) and its width.
HIGHLIGHT_AT = (-0.35, -0.3, 0.18)
#: How far the holder's jaw reaches (face-normalised): a radius beyond the rim, far
#: outside any rim search band, and the render's blurred region stays near the face (a jaw three
#: radii wide made the front-lit views 1.6x slower to render).
JAW_REACH = 2.0
#: Dust grain radii on the part (mm) and sensor-dust shadow sigma (px) and attenuation ranges.
PART_DUST_RADIUS_MM = (0.003, 0.01)
SENSOR_DUST_SIGMA_PX = (4.0, 12.0)
SENSOR_DUST_ATTENUATION = (0.1, 0.35)


def is_plain(scene: Scene) -> bool:
    """Whether none of the per-pixel effects is on (the plain renderer is then used)."""
    return (
        scene.machining_marks == 0.0
        and scene.face_mottle == 0.0
        and scene.specular_highlight == 0.0
        and scene.vignetting == 0.0
        and scene.sensor_dust == 0
        and scene.hot_pixel_fraction == 0.0
    )


def face_shapes(
    scene: Scene,
    index: int,
    face: np.ndarray,
    e1: np.ndarray,
    e2: np.ndarray,
    dark: float,
    bright: float,
) -> list[tuple[float, Any]]:
    """Dust grains on the end face and the holder's jaw, painted over the face."""
    r = 0.5 * scene.cylinder_diameter_mm
    shapes: list[tuple[float, Any]] = []
    if scene.part_dust:
        rng = np.random.default_rng([scene.dust_seed, index, 1])
        for _ in range(scene.part_dust):
            rad = r * math.sqrt(rng.uniform(0.0, 1.0))  # uniform over the face, some on the rim
            phi = rng.uniform(0.0, 2.0 * math.pi)
            size = rng.uniform(*PART_DUST_RADIUS_MM)
            at = face + rad * (math.cos(phi) * e1 + math.sin(phi) * e2)
            shapes.append((0.8 * dark, scene.image_ellipse(index, at, size * e1, size * e2)))
    if scene.occlusion_fraction > 0.0:
        # The jaw's edge is the chord that hides the arc |t - t0| < pi * fraction of the rim.
        t0 = math.radians(scene.occlusion_angle_deg)
        u = math.cos(t0) * e1 + math.sin(t0) * e2
        w = -math.sin(t0) * e1 + math.cos(t0) * e2
        near = math.cos(math.pi * scene.occlusion_fraction)
        reach = JAW_REACH
        corners = [(near, -reach), (reach, -reach), (reach, reach), (near, reach)]
        jaw = np.array([face + r * (p * u + q * w) for p, q in corners])
        shapes.append((1.3 * dark, scene.project(index, jaw)))
    return shapes


def effects(scene: Scene, index: int, face_ellipse: np.ndarray | None) -> dict[str, Any]:
    """Keyword arguments of ``render_realistic`` for microscope ``index``."""
    rng = np.random.default_rng([scene.dust_seed, index, 2])
    dust = np.column_stack(
        [
            rng.uniform(0.0, scene.width, scene.sensor_dust),
            rng.uniform(0.0, scene.height, scene.sensor_dust),
            rng.uniform(*SENSOR_DUST_SIGMA_PX, scene.sensor_dust),
            rng.uniform(*SENSOR_DUST_ATTENUATION, scene.sensor_dust),
        ]
    )
    mic = scene.microscopes[index - 1]
    kwargs: dict[str, Any] = {
        "vignetting": scene.vignetting,
        "sensor_dust": dust,
        "hot_pixel_fraction": scene.hot_pixel_fraction,
        "hot_level": float(2**scene.bits - 1),
        "sensor_seed": int(rng.integers(2**63)),
    }
    if face_ellipse is not None and mic.lighting == "front":
        px_per_mm = face_ellipse[2] / (0.5 * scene.cylinder_diameter_mm)
        kwargs.update(
            face=face_ellipse,
            marks=(scene.machining_marks, scene.machining_pitch_mm * px_per_mm),
            mottle=scene.face_mottle,
            highlight=(*HIGHLIGHT_AT, scene.specular_highlight),
            texture_seed=scene.dust_seed * 8 + index,
        )
    return kwargs


#: Degradations of :func:`degraded_ellipse` (name -> what it adds), for tests and the peer bench.
DEGRADATIONS = ("clean", "texture", "vignetting", "dust", "highlight", "occlusion", "defocus", "all")


def degraded_ellipse(
    rng: np.random.Generator,
    degradation: str = "all",
    *,
    width: int = 400,
    height: int = 340,
    occlusion: float = 0.15,
    bits: int = 8,
    noise_seed: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """A front-lit end face (random sub-pixel centre, axes 110-125 / 85-100 px, random angle) with
    one ``degradation`` of :data:`DEGRADATIONS` (``all``: every one, ``occlusion`` of the rim
    hidden), 2 DN read noise and shot noise (seeded by ``noise_seed`` if given, else by ``rng``:
    the same ``rng`` state and a new ``noise_seed`` film the same part again).
    Returns (image, true ellipse (xc, yc, a, b, theta))."""
    from .._native import render_realistic

    if degradation not in DEGRADATIONS:
        raise ValueError(f"degradation: expected one of {DEGRADATIONS}, got {degradation!r}")
    on = {d: degradation in (d, "all") for d in DEGRADATIONS}
    scale = 2.0 ** (bits - 8)
    dark, bright = 35.0 * scale, 205.0 * scale
    xc, yc = width / 2 + rng.uniform(-8, 8), height / 2 + rng.uniform(-8, 8)
    a, b, theta = rng.uniform(110, 125), rng.uniform(85, 100), rng.uniform(0, math.pi)
    truth = np.array([xc, yc, a, b, theta])
    c, s = math.cos(theta), math.sin(theta)
    axes = np.array([[a * c, -b * s], [a * s, b * c]])  # face-normalised -> image

    def at(u: float, v: float) -> np.ndarray:
        return np.array([xc, yc]) + axes @ np.array([u, v])

    shapes: list[tuple[float, Any]] = [(bright, truth)]
    if on["dust"]:
        for _ in range(5):
            rad, phi = math.sqrt(rng.uniform(0.5, 1.0)), rng.uniform(0, 2 * math.pi)
            p = at(rad * math.cos(phi), rad * math.sin(phi))
            shapes.append((0.8 * dark, (p[0], p[1], rng.uniform(1.0, 3.0), rng.uniform(1.0, 3.0), phi)))
    if on["occlusion"]:
        t0 = rng.uniform(0, 2 * math.pi)
        near = math.cos(math.pi * occlusion)
        u, w = np.array([math.cos(t0), math.sin(t0)]), np.array([-math.sin(t0), math.cos(t0)])
        jaw = [at(*(p * u + q * w)) for p, q in [(near, -3.0), (3.0, -3.0), (3.0, 3.0), (near, 3.0)]]
        shapes.append((1.3 * dark, np.array(jaw)))
    dust = np.zeros((0, 4))
    if on["dust"]:
        dust = np.column_stack(
            [
                rng.uniform(0, width, 4),
                rng.uniform(0, height, 4),
                rng.uniform(*SENSOR_DUST_SIGMA_PX, 4),
                rng.uniform(*SENSOR_DUST_ATTENUATION, 4),
            ]
        )
        # one shadow on the rim
        dust[0, :2] = at(math.cos(theta), math.sin(theta))
    image = render_realistic(
        width,
        height,
        shapes,
        background=dark,
        blur_sigma=rng.uniform(2.0, 3.0) if on["defocus"] else rng.uniform(1.0, 1.5),
        noise_sigma=2.0 * scale,
        shot_gain=0.03 * scale,
        gradient=(0.15, -0.1) if on["vignetting"] else (0.0, 0.0),
        seed=int(rng.integers(2**63)) if noise_seed is None else noise_seed,
        bits=bits,
        face=truth,
        marks=(0.06 if on["texture"] else 0.0, 3.2),
        mottle=0.08 if on["texture"] else 0.0,
        # saturates ~0.5 % of the image (a fit refuses more than 1 % at full scale)
        highlight=(*HIGHLIGHT_AT, 0.35 if on["highlight"] else 0.0),
        texture_seed=int(rng.integers(2**31)),
        vignetting=0.3 if on["vignetting"] else 0.0,
        sensor_dust=dust,
        hot_pixel_fraction=2e-4 if on["dust"] else 0.0,
        hot_level=float(2**bits - 1),
        sensor_seed=int(rng.integers(2**31)),
    )
    return image, truth
