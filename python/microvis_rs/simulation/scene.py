"""The simulated rig: a cylindrical target on a hexapod, imaged by three microscopes.

Geometry (all lengths in mm, angles in degrees at the API):

* Robot frame = the hexapod's work frame. The platform pose is ``[tx, ty, tz, rx, ry, rz]``
  (GCS ``X Y Z U V W``). A point ``q`` of the platform (its position at pose 0) goes to
  ``x = pivot + t + R (q - pivot)`` with ``R = Rz(rz) @ Ry(ry) @ Rx(rx)``: rotations about the
  fixed axes through the pivot point, U first, then V, then W (GCS semantics, ``SPI``).
* The target sits on a connecting rod: at pose 0 its centre is at ``target_centre`` (default
  30 mm above the pivot), so rotations also translate it. The cylinder's axis is along +Y.
  ``target_offset`` (a pose, same composition, about the target centre) models a push of the
  target relative to the platform (the paper's disturbance experiment).
* Microscope i images its *clear imaging plane*: plane coordinates ``(x_w, y_w)`` are robot
  coordinates minus a plane origin: ``(X, Z)`` for microscopes 1 and 3 (optical axis along Y,
  depth = Y), ``(Y, X)`` for microscope 2 (optical axis along Z, depth = Z). A point is
  projected orthographically (telecentric optics) onto the plane and mapped to pixels by the
  paper's homography ``H_i`` (eq. 26). The plane origins are chosen so that the target centre at
  pose 0 images at the sensor centre. ``H_1`` already includes microscope 1's horizontal flip
  (the paper calibrated it on flipped images, so microscope 1 images "like microscope 3": +tx
  moves both end-face ellipses the same way in x); with ``flip_horizontal[0] = False`` the
  delivered image is the unflipped mirror ``u -> W - 1 - u``.
* Defocus: Gaussian blur ``sigma = sigma0 + k |dz|`` px, ``dz`` the depth of the imaged
  feature (the end face nearest to microscopes 1/3, the cylinder axis for microscope 2) from
  the focal plane (through that feature at pose 0, plus ``focus_offset``), with ``k`` chosen so
  that sigma reaches ``sigma_dof_edge`` at half the depth of field.
* Lighting: ``"front"`` = bright end face on a dark background (the rest of the part is as
  dark as the background); ``"back"`` = dark silhouette (part, rod) on a bright background.
* Noise: shot noise (Gaussian with variance ``shot_gain * value``) plus read noise.

Ground truth (``ground_truth``): the 16 features of docs/conventions.md, exact for this model: the
end-face ellipses (the image of a circle under an orthographic projection and a homography is
an exact conic), the two silhouette lines of microscope 2 (the images of the tangent
generators in Hesse form with rho >= 0 (alpha near +pi/2 for the horizontal cylinder); line 1
is the one with the smaller rho, i.e. the upper edge in the image), and the end-edge centres =
the images of the two end-face centres in microscope 2 (the reference point for a grey-weighted
centre of the end-edge region, which is symmetric about it to first order), ``x0, y0`` their
mean.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from .. import paper
from .._native import render_realistic, render_shapes
from ..vocabulary import FEATURE_NAMES
from . import realistic

Lighting = Literal["front", "back"]

#: The paper's homographies (eq. 26), clear imaging plane (mm) -> image (px).
PAPER_H = tuple(paper.HOMOGRAPHIES[f"m{i}"] for i in (1, 2, 3))
#: Robot axes (x_w, y_w, depth) of each microscope's plane coordinates.
PLANE_AXES = ((0, 2, 1), (1, 0, 2), (0, 2, 1))


def rotation_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    """GCS rotation (degrees): U about X first, then V about Y, then W about Z (fixed axes)."""
    a, b, c = np.radians([rx, ry, rz])
    rot_x = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    rot_y = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rot_z = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return rot_z @ rot_y @ rot_x


@dataclass(frozen=True)
class Microscope:
    """One microscope: homography, depth of field, flip, lighting and defocus model."""

    homography: np.ndarray
    axes: tuple[int, int, int]
    depth_of_field_mm: float
    flip_horizontal: bool
    paper_flip: bool
    lighting: Lighting
    sigma0_px: float = 1.0
    sigma_dof_edge_px: float = 2.5
    focus_offset_mm: float = 0.0

    def blur_sigma(self, dz_mm: float) -> float:
        slope = (self.sigma_dof_edge_px - self.sigma0_px) / (self.depth_of_field_mm / 2.0)
        return self.sigma0_px + slope * abs(dz_mm - self.focus_offset_mm)


def _default_microscopes() -> tuple[Microscope, ...]:
    dof, paper_flip = paper.DEPTH_OF_FIELD_MM, paper.FLIP_HORIZONTAL
    lighting: tuple[Lighting, ...] = ("front", "back", "front")
    return tuple(
        Microscope(PAPER_H[i], PLANE_AXES[i], dof[i], paper_flip[i], paper_flip[i], lighting[i])
        for i in range(3)
    )


@dataclass(frozen=True)
class Scene:
    """Scene and rig description; defaults from the paper (:mod:`microvis_rs.paper`)."""

    width: int = paper.SENSOR_PX[0]
    height: int = paper.SENSOR_PX[1]
    bits: int = 8
    target: Literal["cylinder", "sphere"] = "cylinder"
    cylinder_diameter_mm: float = 1.0
    cylinder_length_mm: float = 3.0
    sphere_diameter_mm: float = 0.5
    rod_diameter_mm: float = 0.3
    rim_irregularity_mm: float = 0.002
    rim_seed: int = 1
    pivot: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_centre: tuple[float, float, float] = (0.0, 0.0, 30.0)
    target_offset: tuple[float, ...] = (0.0,) * 6
    microscopes: tuple[Microscope, ...] = field(default_factory=_default_microscopes)
    #: grey levels in 8-bit units (scaled by 2**(bits - 8)): dark, bright
    dark_level: float = 35.0
    bright_level: float = 205.0
    shot_gain: float = 0.03
    read_noise: float = 0.5
    polygon_vertices: int = 2048
    # -- what a real microscope adds (all off here; the ``realistic`` preset, see realistic.py) --
    #: relative amplitude of the concentric turning marks on the end faces, and their pitch (mm)
    machining_marks: float = 0.0
    machining_pitch_mm: float = 0.01
    #: RMS of the low-frequency reflectance variation of the end faces
    face_mottle: float = 0.0
    #: peak of the end faces' specular highlight, relative to their contrast (saturates if high)
    specular_highlight: float = 0.0
    #: width of the rim chamfer (mm) and its grey level as a fraction of the face contrast
    chamfer_mm: float = 0.0
    chamfer_reflectance: float = 0.15
    #: illumination gain 1 + gx (x - W/2)/W + gy (y - H/2)/H
    illumination_gradient: tuple[float, float] = (0.0, 0.0)
    #: relative illumination loss at the image corners
    vignetting: float = 0.0
    #: out-of-focus dust shadows fixed on each sensor, dust grains on each end face (move with it)
    sensor_dust: int = 0
    part_dust: int = 0
    dust_seed: int = 0
    #: fraction of each end-face rim hidden by the holder's jaw, centred at this angle in the face
    occlusion_fraction: float = 0.0
    occlusion_angle_deg: float = 90.0
    #: fraction of each sensor's pixels stuck at full scale
    hot_pixel_fraction: float = 0.0

    # -- geometry -----------------------------------------------------------------------
    def with_offset(self, target_offset: Any) -> Scene:
        """A copy with the target pushed by ``target_offset`` (pose relative to the platform)."""
        off = tuple(float(v) for v in np.asarray(target_offset, dtype=float).reshape(6))
        return replace(self, target_offset=off)

    def _place(self, pose: Any) -> tuple[np.ndarray, np.ndarray]:
        """Target centre and rotation in the robot frame at platform pose ``pose``."""
        p = np.asarray(pose, dtype=float).reshape(6)
        if not np.all(np.isfinite(p)):
            raise ValueError("pose: contains NaN or infinity")
        off = np.asarray(self.target_offset, dtype=float)
        home = np.asarray(self.target_centre, dtype=float) + off[:3]
        rot_off = rotation_matrix(*off[3:])
        rot = rotation_matrix(*p[3:])
        pivot = np.asarray(self.pivot, dtype=float)
        centre = pivot + p[:3] + rot @ (home - pivot)
        return centre, rot @ rot_off

    def _plane_origin(self, index: int) -> np.ndarray:
        """Plane origin (x_w, y_w) such that the pose-0 target centre images at the sensor centre."""
        mic = self.microscopes[index - 1]
        centre = np.array([(self.width - 1) / 2.0, (self.height - 1) / 2.0, 1.0])
        w = np.linalg.solve(mic.homography, centre)
        w = w[:2] / w[2]
        home = np.asarray(self.target_centre, dtype=float)
        return home[list(mic.axes[:2])] - w

    def _homography(self, index: int) -> np.ndarray:
        """Plane (mm, relative to the plane origin) -> delivered image (px)."""
        mic = self.microscopes[index - 1]
        h = mic.homography
        if mic.flip_horizontal != mic.paper_flip:
            flip = np.array([[-1.0, 0.0, self.width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
            h = flip @ h
        return h

    def project(self, index: int, points: np.ndarray) -> np.ndarray:
        """Robot-frame points (n x 3, mm) -> pixel coordinates (n x 2) in microscope ``index``."""
        mic = self.microscopes[index - 1]
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        plane = pts[:, list(mic.axes[:2])] - self._plane_origin(index)
        hom = np.column_stack([plane, np.ones(len(plane))]) @ self._homography(index).T
        return hom[:, :2] / hom[:, 2:3]

    def plane_to_image(self, index: int, plane_xy: np.ndarray) -> np.ndarray:
        """Clear-imaging-plane points (n x 2, mm, paper coordinates) -> pixels (``H_i`` applied)."""
        xy = np.atleast_2d(np.asarray(plane_xy, dtype=float))
        hom = np.column_stack([xy, np.ones(len(xy))]) @ self._homography(index).T
        return hom[:, :2] / hom[:, 2:3]

    def image_ellipse(self, index: int, centre: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
        """Exact image ellipse (xc, yc, a, b, theta) of the 3-D ellipse centre + e1 cos + e2 sin."""
        mic = self.microscopes[index - 1]
        sel = list(mic.axes[:2])
        m = centre[sel] - self._plane_origin(index)
        a = np.column_stack([e1[sel], e2[sel]])
        ai = np.linalg.inv(a)
        q = ai.T @ ai
        conic = np.block([[q, (-q @ m)[:, None]], [(-q @ m)[None, :], np.array([[m @ q @ m - 1.0]])]])
        hi = np.linalg.inv(self._homography(index))
        return conic_to_ellipse(hi.T @ conic @ hi)

    def _axis_frame(self, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cylinder axis (robot +Y at rest) and two unit vectors spanning its end faces."""
        return (
            rot @ np.array([0.0, 1.0, 0.0]),
            rot @ np.array([1.0, 0.0, 0.0]),
            rot @ np.array([0.0, 0.0, 1.0]),
        )

    def _end_face(self, index: int, centre: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Centre of the end face that microscope ``index`` (1: -Y side, 3: +Y side) looks at."""
        axis, _, _ = self._axis_frame(rot)
        sign = -1.0 if index == 1 else 1.0
        return centre + sign * 0.5 * self.cylinder_length_mm * axis

    def defocus_sigma(self, index: int, pose: Any) -> float:
        """Blur sigma (px) of microscope ``index`` at ``pose``."""
        mic = self.microscopes[index - 1]
        centre, rot = self._place(pose)
        home_centre, home_rot = self._place(np.zeros(6))
        if index == 2 or self.target == "sphere":
            feature, ref = centre, home_centre
        else:
            feature, ref = self._end_face(index, centre, rot), self._end_face(index, home_centre, home_rot)
        depth = mic.axes[2]
        return mic.blur_sigma(float(feature[depth] - ref[depth]))

    # -- ground truth ---------------------------------------------------------------------
    def ground_truth(self, pose: Any) -> dict[str, Any]:
        """True features at ``pose``: ``features`` (16, docs/conventions.md order), per-view details."""
        centre, rot = self._place(pose)
        axis, e1, e2 = self._axis_frame(rot)
        r = 0.5 * self.cylinder_diameter_mm
        if self.target == "sphere":
            rs = 0.5 * self.sphere_diameter_mm
            views = {i: self._sphere_ellipse(i, centre, rs) for i in (1, 2, 3)}
            return {"target_centre": centre, "rotation": rot, "sphere_ellipses": views}
        rf = r - self.chamfer_mm  # the flat face the microscopes see inside the chamfer
        ell1 = self.image_ellipse(1, self._end_face(1, centre, rot), rf * e1, rf * e2)
        ell3 = self.image_ellipse(3, self._end_face(3, centre, rot), rf * e1, rf * e2)
        lines, _ = self._silhouette(2, self._end_face(1, centre, rot), self._end_face(3, centre, rot), r)
        edge_centres = self.project(
            2, np.array([self._end_face(1, centre, rot), self._end_face(3, centre, rot)])
        )
        x0, y0 = edge_centres.mean(axis=0)
        features = np.concatenate([ell1, ell3, lines[0], lines[1], [x0, y0]])
        return {
            "features": features,
            "names": FEATURE_NAMES,
            "ellipse1": ell1,
            "ellipse3": ell3,
            "lines": lines,
            "edge_centres": edge_centres,
            "target_centre": centre,
            "rotation": rot,
            "axis": axis,
            "blur_sigma": [self.defocus_sigma(i, pose) for i in (1, 2, 3)],
        }

    def _sphere_ellipse(self, index: int, centre: np.ndarray, radius: float) -> np.ndarray:
        """The sphere's outline projects orthographically to a circle in the plane."""
        mic = self.microscopes[index - 1]
        u, v = np.zeros(3), np.zeros(3)
        u[mic.axes[0]], v[mic.axes[1]] = radius, radius
        return self.image_ellipse(index, centre, u, v)

    def _silhouette(
        self, index: int, p1: np.ndarray, p2: np.ndarray, radius: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Outline of the finite cylinder p1-p2 in the view: (two Hesse lines of the tangent
        generators sorted by rho, polygon of the outline in pixels)."""
        mic = self.microscopes[index - 1]
        sel = list(mic.axes[:2])
        axis = (p2 - p1) / np.linalg.norm(p2 - p1)
        helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
        f1 = np.cross(axis, helper)
        f1 /= np.linalg.norm(f1)
        f2 = np.cross(axis, f1)
        a = radius * np.column_stack([f1[sel], f2[sel]])  # plane ellipse x = c + a (cos, sin)
        t = (p2 - p1)[sel]
        n = np.array([-t[1], t[0]]) if np.linalg.norm(t) > 1e-12 else np.array([1.0, 0.0])
        u_star = a.T @ n
        phi0 = math.atan2(u_star[1], u_star[0])  # support point in direction +n
        mid = phi0 + 0.5 * math.pi
        back = (a @ np.array([math.cos(mid), math.sin(mid)])) @ t < 0
        step = math.pi if back else -math.pi
        k = self.polygon_vertices
        phis = phi0 + step * np.arange(k + 1) / k
        ring = np.column_stack([np.cos(phis), np.sin(phis)]) @ a.T
        c1, c2 = p1[sel], p2[sel]
        outline3 = np.vstack([c1 + ring, c2 - ring])  # back half of end 1, front half of end 2

        def to_image(plane_pts: np.ndarray) -> np.ndarray:
            return self.plane_to_image(index, plane_pts - self._plane_origin(index))

        poly = to_image(outline3)
        tangent = to_image(np.array([c1 + ring[0], c2 + ring[0], c1 - ring[0], c2 - ring[0]]))
        lines = np.array([_hesse(tangent[0], tangent[1]), _hesse(tangent[2], tangent[3])])
        lines = lines[np.argsort(lines[:, 0])]
        return lines, poly

    # -- rendering ------------------------------------------------------------------------
    def shapes(self, index: int, pose: Any) -> tuple[float, list[tuple[float, Any]]]:
        """Background level and the (value, ellipse or polygon) list of view ``index``."""
        if index not in (1, 2, 3):
            raise ValueError(f"index: expected a microscope number 1, 2 or 3, got {index!r}")
        mic = self.microscopes[index - 1]
        scale = 2.0 ** (self.bits - 8)
        dark, bright = self.dark_level * scale, self.bright_level * scale
        centre, rot = self._place(pose)
        _, e1, e2 = self._axis_frame(rot)
        r = 0.5 * self.cylinder_diameter_mm
        if mic.lighting == "front":
            background, part = dark, bright
        else:
            background, part = bright, dark
        shapes: list[tuple[float, Any]] = []
        if self.target == "sphere":
            shapes.append((part, self._sphere_ellipse(index, centre, 0.5 * self.sphere_diameter_mm)))
            return background, shapes
        if mic.lighting == "back":
            rod_top = centre
            rod_bottom = centre - rot @ np.array([0.0, 0.0, self.target_centre[2]])
            _, rod = self._silhouette(index, rod_top, rod_bottom, 0.5 * self.rod_diameter_mm)
            shapes.append((part, rod))
            p1, p2 = self._end_face(1, centre, rot), self._end_face(3, centre, rot)
            _, outline = self._silhouette(index, p1, p2, r)
            shapes.append((part, outline))
        else:
            face = self._end_face(index, centre, rot)
            rims = [(part, r)]
            if self.chamfer_mm > 0:
                rims = [
                    (background + self.chamfer_reflectance * (part - background), r),
                    (part, r - self.chamfer_mm),
                ]
            for value, radius in rims:
                if self.rim_irregularity_mm > 0:
                    shapes.append((value, self._irregular_rim(index, face, radius, e1, e2)))
                else:
                    shapes.append((value, self.image_ellipse(index, face, radius * e1, radius * e2)))
            shapes += realistic.face_shapes(self, index, face, e1, e2, dark, bright)
        return background, shapes

    def _face_ellipse(self, index: int, pose: Any) -> np.ndarray | None:
        """The image ellipse of the whole end face microscope ``index`` sees (None: no end face)."""
        if self.target != "cylinder" or index == 2:
            return None
        centre, rot = self._place(pose)
        _, e1, e2 = self._axis_frame(rot)
        r = 0.5 * self.cylinder_diameter_mm
        return self.image_ellipse(index, self._end_face(index, centre, rot), r * e1, r * e2)

    def _irregular_rim(
        self, index: int, face: np.ndarray, r: float, e1: np.ndarray, e2: np.ndarray
    ) -> np.ndarray:
        """Rim radius r + d(phi) (see :func:`_rim_profile`), projected into view ``index``."""
        cos, sin, d = _rim_profile(self.rim_seed, index, 4 * self.polygon_vertices, self.rim_irregularity_mm)
        rad = r + d
        pts = face + (rad * cos)[:, None] * e1 + (rad * sin)[:, None] * e2
        return self.project(index, pts)

    def render(
        self,
        index: int,
        pose: Any,
        *,
        seed: int = 0,
        noise: bool = True,
        float_output: bool = False,
    ) -> np.ndarray:
        """Image of microscope ``index`` (1, 2, 3) at platform pose ``pose``."""
        background, shapes = self.shapes(index, pose)
        scale = 2.0 ** (self.bits - 8)
        common: dict[str, Any] = {
            "background": background,
            "blur_sigma": self.defocus_sigma(index, pose),
            "noise_sigma": self.read_noise * scale if noise else 0.0,
            "shot_gain": self.shot_gain * scale if noise else 0.0,
            "gradient": self.illumination_gradient,
            "seed": seed,
            "bits": self.bits,
            "float_output": float_output,
        }
        if realistic.is_plain(self):
            return render_shapes(self.width, self.height, shapes, **common)
        extra = realistic.effects(self, index, self._face_ellipse(index, pose))
        return render_realistic(self.width, self.height, shapes, **common, **extra)


@functools.lru_cache(maxsize=16)
def _rim_profile(
    seed: int, index: int, vertices: int, irregularity_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cos phi, sin phi, d(phi)) of an irregular rim of ``vertices`` points: d = harmonics 3..8
    with seeded N(0, 1/k^2) weights, RMS-scaled to ``irregularity_mm`` (harmonics 0-2 would move
    or reshape the ellipse itself). It depends on no pose, so every frame reuses it."""
    rng = np.random.default_rng([seed, index])
    k = np.arange(3, 9)
    ca, cb = rng.normal(size=6) / k, rng.normal(size=6) / k
    scale = irregularity_mm / math.sqrt(0.5 * float(np.sum(ca**2 + cb**2)))
    phi = 2 * math.pi * np.arange(vertices) / vertices
    d = scale * (np.cos(np.outer(phi, k)) @ ca + np.sin(np.outer(phi, k)) @ cb)
    profile = (np.cos(phi), np.sin(phi), d)
    for a in profile:
        a.flags.writeable = False
    return profile


# The [scene] table of ``microvis hexapod-sim --config FILE``: key -> (what it must be, check). The
# emulator process validates it and publishes it on its pose channel, so that cameras in another
# process render the same scene (see ``pose_channel``). ``noise`` and ``seed`` are camera options.
def _number(minimum: float, *, positive: bool = False) -> Any:
    def check(value: Any) -> bool:
        return (
            isinstance(value, int | float)
            and not isinstance(value, bool)
            and math.isfinite(value)
            and (value > minimum if positive else value >= minimum)
        )

    return check


def _integer(minimum: int, maximum: float = math.inf) -> Any:
    return lambda value: (
        isinstance(value, int) and not isinstance(value, bool) and minimum <= value <= maximum
    )


MAX_SIDE_PX = 16384  # the native renderers' largest image side (render::MAX_SIDE)


SCENE_KEYS: dict[str, tuple[str, Any]] = {
    "target": ("'cylinder' or 'sphere'", lambda v: v in ("cylinder", "sphere")),
    "width": (f"an integer in [16, {MAX_SIDE_PX}] (pixels)", _integer(16, MAX_SIDE_PX)),
    "height": (f"an integer in [16, {MAX_SIDE_PX}] (pixels)", _integer(16, MAX_SIDE_PX)),
    "bits": ("8, 12 or 16", lambda v: v in (8, 12, 16) and not isinstance(v, bool)),
    "cylinder_diameter_mm": ("a positive number", _number(0.0, positive=True)),
    "cylinder_length_mm": ("a positive number", _number(0.0, positive=True)),
    "sphere_diameter_mm": ("a positive number", _number(0.0, positive=True)),
    "rod_diameter_mm": ("a positive number", _number(0.0, positive=True)),
    "rim_irregularity_mm": ("a number >= 0", _number(0.0)),
    "rim_seed": ("an integer >= 0", _integer(0)),
    "target_centre": (
        "[x, y, z] finite numbers (mm)",
        lambda v: isinstance(v, list | tuple) and len(v) == 3 and all(_number(-math.inf)(x) for x in v),
    ),
    "lighting": (
        "three of 'front' / 'back' (microscopes 1, 2, 3)",
        lambda v: isinstance(v, list | tuple) and len(v) == 3 and all(x in ("front", "back") for x in v),
    ),
    "dark_level": ("a number >= 0 (8-bit grey levels)", _number(0.0)),
    "bright_level": ("a number >= 0 (8-bit grey levels)", _number(0.0)),
    "shot_gain": ("a number >= 0", _number(0.0)),
    "read_noise": ("a number >= 0", _number(0.0)),
    "preset": ("'default' or 'realistic' (the other keys override it)", lambda v: v in SCENE_PRESETS),
    "machining_marks": ("a number >= 0", _number(0.0)),
    "machining_pitch_mm": ("a positive number", _number(0.0, positive=True)),
    "face_mottle": ("a number >= 0", _number(0.0)),
    "specular_highlight": ("a number >= 0", _number(0.0)),
    "chamfer_mm": ("a number >= 0 (mm, less than the radius)", _number(0.0)),
    "chamfer_reflectance": ("a number >= 0", _number(0.0)),
    "illumination_gradient": (
        "[gx, gy] finite numbers",
        lambda v: isinstance(v, list | tuple) and len(v) == 2 and all(_number(-math.inf)(x) for x in v),
    ),
    "vignetting": ("a number in [0, 1)", lambda v: _number(0.0)(v) and v < 1.0),
    "sensor_dust": ("an integer >= 0", _integer(0)),
    "part_dust": ("an integer >= 0", _integer(0)),
    "dust_seed": ("an integer >= 0", _integer(0)),
    "occlusion_fraction": ("a number in [0, 0.5]", lambda v: _number(0.0)(v) and v <= 0.5),
    "occlusion_angle_deg": ("a finite number (deg)", _number(-math.inf)),
    "hot_pixel_fraction": ("a number in [0, 0.01]", lambda v: _number(0.0)(v) and v <= 0.01),
    "focus_offset_mm": (
        "[f1, f2, f3] finite numbers (mm, microscopes 1, 2, 3)",
        lambda v: isinstance(v, list | tuple) and len(v) == 3 and all(_number(-math.inf)(x) for x in v),
    ),
    "noise": ("true or false", lambda v: isinstance(v, bool)),
    "seed": ("an integer >= 0", _integer(0)),
}
_CAMERA_KEYS = ("noise", "seed")
#: Named sets of scene keys: ``default`` is today's clean scene, ``realistic`` adds texture,
#: chamfer, uneven light, dust, occlusion, defocus and sensor defects (``realistic.REALISTIC``).
SCENE_PRESETS: dict[str, dict[str, Any]] = {"default": {}, "realistic": realistic.REALISTIC}


def parse_scene_table(table: Any) -> tuple[Scene, dict[str, Any]]:
    """The ``[scene]`` table (every key optional, see :data:`SCENE_KEYS`) -> (the :class:`Scene`,
    the camera options ``noise`` and ``seed`` that were given). Errors name the key:
    ``[scene].bits: expected 8, 12 or 16, got 10``."""
    if not isinstance(table, Mapping):
        raise TypeError(f"[scene]: expected a table, got {type(table).__name__}")
    fields: dict[str, Any] = {}
    camera: dict[str, Any] = {}
    microscopes: dict[str, Any] = {}
    preset = table.get("preset", "default")
    if preset not in SCENE_PRESETS:
        raise ValueError(f"[scene].preset: expected one of {sorted(SCENE_PRESETS)}, got {preset!r}")
    for key, value in {**SCENE_PRESETS[preset], **table}.items():
        if key not in SCENE_KEYS:
            raise ValueError(f"[scene].{key}: unknown key; expected one of {sorted(SCENE_KEYS)}")
        what, check = SCENE_KEYS[key]
        if not check(value):
            raise ValueError(f"[scene].{key}: expected {what}, got {value!r}")
        if key in _CAMERA_KEYS:
            camera[key] = value
        elif key == "target_centre":
            fields[key] = tuple(float(x) for x in value)
        elif key == "lighting" or key == "focus_offset_mm":
            microscopes[key] = value
        elif key == "preset":
            continue
        elif key == "illumination_gradient":
            fields[key] = tuple(float(x) for x in value)
        else:
            fields[key] = value
    if microscopes:
        mics = _default_microscopes()
        lights = microscopes.get("lighting", [m.lighting for m in mics])
        focus = microscopes.get("focus_offset_mm", [m.focus_offset_mm for m in mics])
        fields["microscopes"] = tuple(
            replace(m, lighting=light, focus_offset_mm=float(f))
            for m, light, f in zip(mics, lights, focus, strict=True)
        )
    return Scene(**fields), camera


def scene_preset(name: str, **overrides: Any) -> Scene:
    """The scene of preset ``name`` (see :data:`SCENE_PRESETS`), with ``[scene]`` keys overridden."""
    scene, _ = parse_scene_table({"preset": name, **overrides})
    return scene


def conic_to_ellipse(conic: np.ndarray) -> np.ndarray:
    """(xc, yc, a, b, theta) of the ellipse x^T C x = 0 (homogeneous 3x3 symmetric C)."""
    c = 0.5 * (conic + conic.T)
    q, lin, f = c[:2, :2], c[:2, 2], c[2, 2]
    centre = -np.linalg.solve(q, lin)
    k = centre @ q @ centre - f
    evals, evecs = np.linalg.eigh(q / k)
    a, b = 1.0 / math.sqrt(evals[0]), 1.0 / math.sqrt(evals[1])
    theta = math.atan2(evecs[1, 0], evecs[0, 0])
    theta = (theta + math.pi / 2) % math.pi - math.pi / 2
    if theta <= -math.pi / 2:
        theta += math.pi
    return np.array([centre[0], centre[1], a, b, theta])


def _hesse(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Line through p and q as (rho, alpha): x cos(alpha) + y sin(alpha) = rho, rho >= 0."""
    d = q - p
    length = math.hypot(d[0], d[1])
    if length == 0.0:  # a generator seen end-on has no line
        return np.array([math.nan, math.nan])
    n = np.array([-d[1], d[0]]) / length
    rho = float(n @ p)
    if rho < 0:
        n, rho = -n, -rho
    return np.array([rho, math.atan2(n[1], n[0])])
