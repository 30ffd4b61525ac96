"""Clear imaging planes and homographies of the three microscopes (paper III.A-B, eqs. 16-21).

For microscope i the calibration sphere, moved by the hexapod through the depth of field, is in
best focus on the clear imaging plane ``A x + B y + C z = 1`` (robot frame, mm). The plane's angle to
the nominal image plane is ``theta_i = arccos(|n . d_i|)`` (eq. 20 with ``d_i`` the nominal viewing
axis: robot Y for microscopes 1 and 3, Z for 2; in the paper's frame ``e1`` that component is C).
Plane coordinates ``(x_w, y_w)`` run along the nominal image axes tilted with the plane (the minimal
rotation taking ``d_i`` onto the plane normal; for a tilt about one axis this is eq. 19), from the
first calibration point (the origin of eq. 21). ``H_i`` maps plane coordinates to pixels (eq. 17).

A pixel maps back to the point of the plane it images (eq. 18, then 19 and 21). A microscope sees
along its plane normal, so the imaged point lies on the line through that plane point along the
normal; an end-face centre is where the line from microscope 1 (or 3) meets the line from the end
edge seen by microscope 2. With orthogonal axes this is the paper's rule (x, y from the end view, z
from the side view); with slightly tilted axes the closest point of the two lines stays exact.
"""

from __future__ import annotations

import datetime
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import _native
from .._native import __version__

_X, _Y, _Z = np.eye(3)
# Nominal viewing axis and image axes (robot frame) per microscope; paper III.A: X_ei along robot
# Z, Y_ei along robot X. Microscope 2 sees the side: its image axes run along Y and X.
NOMINAL_FRAMES: dict[str, tuple[np.ndarray, np.ndarray]] = {
    "m1": (_Y, np.array([_Z, _X])),
    "m2": (_Z, np.array([_Y, _X])),
    "m3": (-_Y, np.array([_Z, _X])),
}
# A homography has 8 parameters: 4 points fit it exactly and leave a residual of rounding (~1e-13 px)
# that says nothing of the fit; 6 points give 12 equations, 4 of them left to judge the fit by.
MIN_POINTS = 6
FILE_FORMAT = "microvis-calibration"
FILE_VERSION = 1


class CalibrationError(RuntimeError):
    """A calibration does not fit (residual too large, too few or degenerate points)."""


class CalibrationFileError(ValueError):
    """A calibration file is invalid; the message starts with the offending key."""


def fit_plane(points: np.ndarray, reference: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Least-squares ``[A, B, C]`` with ``A x + B y + C z = 1`` for ``x, y, z`` measured from
    ``reference`` (default: the robot origin, as in the paper), and the rms point-plane distance (mm).

    The form cannot hold a plane through ``reference``; the calibration therefore measures from a
    point 1 mm behind the plane along the viewing axis (a plane of best focus through the hexapod's
    home would otherwise be unrepresentable)."""
    points = np.asarray(points, float)
    if reference is not None:
        points = points - np.asarray(reference, float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3:
        raise ValueError(f"points: expected an (n >= 3, 3) array, got shape {points.shape}")
    abc, _, rank, _ = np.linalg.lstsq(points, np.ones(len(points)), rcond=None)
    if rank < 3:
        raise CalibrationError(f"the {len(points)} plane points are collinear or pass through the origin")
    norm = float(np.linalg.norm(abc))
    distances = (points @ abc - 1.0) / norm
    return abc, float(np.sqrt(np.mean(distances**2)))


def plane_angle_deg(abc: np.ndarray, view: np.ndarray) -> float:
    """Eq. 20: the angle between the plane and the nominal image plane (normal ``view``)."""
    cosine = abs(float(np.dot(abc, view))) / float(np.linalg.norm(abc))
    return math.degrees(math.acos(min(1.0, cosine)))


def _minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation about ``a x b`` taking unit ``a`` onto unit ``b`` (Rodrigues)."""
    v, c = np.cross(a, b), float(np.dot(a, b))
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


@dataclass(frozen=True)
class CameraCalibration:
    """One microscope: its clear imaging plane, plane frame and homography (plane mm -> px)."""

    name: str
    plane: np.ndarray  # [A, B, C], coordinates measured from plane_reference
    plane_reference: np.ndarray  # robot frame, mm
    theta_deg: float
    origin: np.ndarray  # robot frame, mm (the first calibration point)
    axes: np.ndarray  # 2 x 3, the plane's x_w and y_w directions
    view: np.ndarray  # unit plane normal, oriented like the nominal viewing axis
    homography: np.ndarray  # 3 x 3, normalised (H[2, 2] = 1)
    rms_px: float
    plane_rms_mm: float
    points: int

    def to_plane(self, pixels: np.ndarray) -> np.ndarray:
        """Eq. 18: pixels (n x 2) -> plane coordinates (n x 2, mm)."""
        return np.asarray(_native.apply_homography_inverse(self.homography, np.atleast_2d(pixels)), float)

    def to_robot(self, pixels: np.ndarray) -> np.ndarray:
        """Eqs. 18, 19, 21: pixels (n x 2) -> the imaged points of the plane, robot frame (n x 3)."""
        return self.origin + self.to_plane(pixels) @ self.axes


def calibrate_camera(
    name: str,
    points: np.ndarray,
    pixels: np.ndarray,
    *,
    max_rms_px: float = 1.0,
    max_plane_mm: float = 0.02,
) -> CameraCalibration:
    """Plane, angle, frame and homography from sphere centres at best focus: ``points`` (n x 3,
    hexapod-known, mm) imaged at ``pixels`` (n x 2). Raises :class:`CalibrationError` when the plane
    or the homography does not fit within the limits."""
    if name not in NOMINAL_FRAMES:
        raise ValueError(f"name: expected one of {sorted(NOMINAL_FRAMES)}, got {name!r}")
    points, pixels = np.asarray(points, float), np.asarray(pixels, float)
    if pixels.shape != (len(points), 2):
        raise ValueError(f"pixels: expected shape ({len(points)}, 2) to match points, got {pixels.shape}")
    if len(points) < MIN_POINTS:
        raise CalibrationError(
            f"{name}: {len(points)} points; the 8-parameter homography needs at least {MIN_POINTS} "
            "to be over-determined, so that its residual measures the fit"
        )
    nominal_view, nominal_axes = NOMINAL_FRAMES[name]
    reference = points.mean(axis=0) - nominal_view
    abc, plane_rms = fit_plane(points, reference)
    if plane_rms > max_plane_mm:
        raise CalibrationError(
            f"{name}: best-focus points are {plane_rms * 1e3:.1f} um rms off their plane "
            f"(> {max_plane_mm * 1e3:g} um)"
        )
    normal = abc / np.linalg.norm(abc)
    normal = normal if normal @ nominal_view >= 0 else -normal
    axes = nominal_axes @ _minimal_rotation(nominal_view, normal).T
    origin = points[0] - (((points[0] - reference) @ abc - 1.0) / (abc @ abc)) * abc  # onto the plane
    plane_xy = (points - origin) @ axes.T
    fitted = _native.estimate_homography(plane_xy, pixels)
    h = np.asarray(fitted.matrix, float)
    h = h / h[2, 2]
    if not fitted.rms_px <= max_rms_px:
        raise CalibrationError(f"{name}: homography residual {fitted.rms_px:.3g} px rms > {max_rms_px:g} px")
    return CameraCalibration(
        name,
        abc,
        reference,
        plane_angle_deg(abc, nominal_view),
        origin,
        axes,
        normal,
        h,
        float(fitted.rms_px),
        plane_rms,
        len(points),
    )


def closest_point(lines: Sequence[tuple[np.ndarray, np.ndarray, float]]) -> tuple[np.ndarray, float]:
    """The point minimising ``sum w_i dist(x, line_i)^2`` over lines ``(point, direction, w)``, and
    the largest distance from it to a line (mm). Weights ``1 / sigma^2`` let the precise views
    carry the coordinates they share (with equal weights, the midpoint of the common normal)."""
    normal_matrix, rhs = np.zeros((3, 3)), np.zeros(3)
    projectors = []
    for q, d, w in lines:
        d = d / np.linalg.norm(d)
        projector = np.eye(3) - np.outer(d, d)
        projectors.append((projector, q))
        normal_matrix += w * projector
        rhs += w * projector @ q
    eigenvalues = np.linalg.eigvalsh(normal_matrix)
    if eigenvalues[0] <= 1e-9 * eigenvalues[-1]:
        raise CalibrationError("the viewing directions of the microscopes are parallel")
    x = np.linalg.solve(normal_matrix, rhs)
    return x, max(float(np.linalg.norm(p @ (x - q))) for p, q in projectors)


def _px_per_mm(h: np.ndarray) -> float:
    return math.sqrt(abs(float(np.linalg.det(h[:2, :2]))))


@dataclass(frozen=True)
class TargetPose:
    """Reconstructed end-face centres P1, P2 (robot frame, mm), position (eq. 16) and unit axis."""

    p1: np.ndarray
    p2: np.ndarray
    gap_mm: float  # worst distance between the two viewing lines of an end-face centre

    @property
    def position(self) -> np.ndarray:
        return (self.p1 + self.p2) / 2

    @property
    def axis(self) -> np.ndarray:
        v = self.p2 - self.p1
        return v / np.linalg.norm(v)


def rotation_error_deg(axis: np.ndarray, goal_axis: np.ndarray) -> np.ndarray:
    """Eqs. 22-24: the rotation vector ``f * theta`` (deg) taking ``axis`` onto ``goal_axis``."""
    f = np.cross(axis, goal_axis)
    sine = float(np.linalg.norm(f))
    theta = math.atan2(sine, float(np.dot(axis, goal_axis)))  # = arccos of eq. 22, accurate near 0
    if sine < 1e-15:
        return np.zeros(3)
    return np.degrees(f / sine * theta)


@dataclass
class Calibration:
    cameras: dict[str, CameraCalibration]
    provenance: dict[str, Any] = field(default_factory=dict)

    def reconstruct(
        self,
        ellipse_centres: np.ndarray,
        edge_centres: np.ndarray,
        *,
        ellipse_std_px: float = 0.05,
        edge_std_px: float = 0.3,
    ) -> TargetPose:
        """P1, P2 from the end-face ellipse centres (microscopes 1, 3) and the two end-edge centres
        (microscope 2, in either order). Each end face takes the end edge nearest its own microscope
        along that microscope's viewing direction: the viewing lines cannot tell them apart, since
        with the axis along Y both end faces' lines meet both edges' lines. The stds weight the
        views (see :func:`closest_point`)."""
        m1, m2, m3 = self.cameras["m1"], self.cameras["m2"], self.cameras["m3"]
        edges = m2.to_robot(np.asarray(edge_centres, float))
        # m1 sees the end face first along m1.view, m3 the one first along m3.view.
        nearer_m1 = float(np.dot(edges[0] - edges[1], m1.view - m3.view)) <= 0.0
        ends = [
            (m1, m1.to_robot(ellipse_centres[0])[0], edges[0 if nearer_m1 else 1]),
            (m3, m3.to_robot(ellipse_centres[1])[0], edges[1 if nearer_m1 else 0]),
        ]
        w_edge = (_px_per_mm(m2.homography) / edge_std_px) ** 2
        points, gaps = [], []
        for cam, q, edge in ends:
            w_end = (_px_per_mm(cam.homography) / ellipse_std_px) ** 2
            point, gap = closest_point([(q, cam.view, w_end), (edge, m2.view, w_edge)])
            points.append(point)
            gaps.append(gap)
        return TargetPose(points[0], points[1], max(gaps))

    # ---------------------------------------------------------------- files
    def save(self, path: str | Path) -> None:
        cameras = {
            name: {
                "plane_abc": c.plane.tolist(),
                "plane_reference_mm": c.plane_reference.tolist(),
                "theta_deg": c.theta_deg,
                "origin_mm": c.origin.tolist(),
                "axes": c.axes.tolist(),
                "view": c.view.tolist(),
                "homography": c.homography.tolist(),
                "rms_px": c.rms_px,
                "plane_rms_mm": c.plane_rms_mm,
                "points": c.points,
            }
            for name, c in self.cameras.items()
        }
        data = {
            "format": FILE_FORMAT,
            "version": FILE_VERSION,
            "provenance": self.provenance,
            "cameras": cameras,
        }
        Path(path).write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read and validate a file written by :meth:`save`; errors name the key."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise CalibrationFileError(f"{path}: not JSON ({exc})") from None
        return cls.from_dict(data, str(path))

    @classmethod
    def from_dict(cls, data: Any, source: str = "<calibration>") -> Calibration:
        def fail(key: str, what: str) -> CalibrationFileError:
            return CalibrationFileError(f"{key}: {what} ({source})")

        if not isinstance(data, dict):
            raise fail("<top>", "expected a JSON object")
        if data.get("format") != FILE_FORMAT or data.get("version") != FILE_VERSION:
            raise fail("format", f"expected format {FILE_FORMAT!r} version {FILE_VERSION}")
        provenance = data.get("provenance")
        if not isinstance(provenance, dict):
            raise fail("provenance", "expected an object (rig, date, software_version, residuals)")
        raw = data.get("cameras")
        if not isinstance(raw, dict) or sorted(raw) != ["m1", "m2", "m3"]:
            raise fail("cameras", "expected the three microscopes m1, m2, m3")
        shapes = {
            "plane_abc": (3,),
            "plane_reference_mm": (3,),
            "origin_mm": (3,),
            "axes": (2, 3),
            "view": (3,),
            "homography": (3, 3),
        }
        cameras = {}
        for name, entry in raw.items():
            if not isinstance(entry, dict):
                raise fail(f"cameras.{name}", "expected an object")
            unknown = set(entry) - {*shapes, "theta_deg", "rms_px", "plane_rms_mm", "points"}
            if unknown:
                raise fail(f"cameras.{name}.{sorted(unknown)[0]}", "unknown key")
            arrays = {}
            for key, shape in shapes.items():
                try:
                    value = np.array(entry[key], dtype=float)
                except (KeyError, TypeError, ValueError):
                    raise fail(f"cameras.{name}.{key}", f"expected numbers of shape {shape}") from None
                if value.shape != shape or not np.all(np.isfinite(value)):
                    raise fail(f"cameras.{name}.{key}", f"expected finite numbers of shape {shape}")
                arrays[key] = value
            scalars: dict[str, float] = {}
            for key in ("theta_deg", "rms_px", "plane_rms_mm", "points"):
                number = entry.get(key)
                if (
                    isinstance(number, bool)
                    or not isinstance(number, int | float)
                    or not math.isfinite(number)
                    or number < 0
                ):
                    raise fail(f"cameras.{name}.{key}", f"expected a finite number >= 0, got {number!r}")
                scalars[key] = number
            view, axes, h = arrays["view"], arrays["axes"], arrays["homography"]
            if abs(np.linalg.norm(view) - 1) > 1e-6 or not np.allclose(axes @ axes.T, np.eye(2), atol=1e-6):
                raise fail(f"cameras.{name}.axes", "expected orthonormal axes and a unit view")
            if np.max(np.abs(axes @ view)) > 1e-6:
                raise fail(f"cameras.{name}.view", "expected the view normal to the plane axes")
            if abs(np.linalg.det(h)) < 1e-12 * np.abs(h).max() ** 3:
                raise fail(f"cameras.{name}.homography", "singular matrix")
            theta = plane_angle_deg(arrays["plane_abc"], NOMINAL_FRAMES[name][0])
            if abs(theta - scalars["theta_deg"]) > 1e-6:
                raise fail(
                    f"cameras.{name}.theta_deg", f"{scalars['theta_deg']} disagrees with plane_abc ({theta})"
                )
            cameras[name] = CameraCalibration(
                name,
                arrays["plane_abc"],
                arrays["plane_reference_mm"],
                float(scalars["theta_deg"]),
                arrays["origin_mm"],
                axes,
                view,
                h,
                float(scalars["rms_px"]),
                float(scalars["plane_rms_mm"]),
                int(scalars["points"]),
            )
        return cls(cameras, provenance)


def provenance(rig: str, cameras: Mapping[str, CameraCalibration], **extra: Any) -> dict[str, Any]:
    """Where a calibration comes from: rig, UTC date, software version and the residuals."""
    return {
        "rig": rig,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "software_version": __version__,
        "residuals": {n: {"rms_px": c.rms_px, "plane_rms_mm": c.plane_rms_mm} for n, c in cameras.items()},
        **extra,
    }


def calibrate_from_points(
    observations: Mapping[str, tuple[np.ndarray, np.ndarray]], *, rig: str = "unknown", **limits: float
) -> Calibration:
    """A :class:`Calibration` from ``{"m1": (points, pixels), "m2": ..., "m3": ...}``."""
    missing = sorted({"m1", "m2", "m3"} - set(observations))
    if missing:
        raise ValueError(f"observations: missing microscopes {missing}")
    cameras = {
        name: calibrate_camera(name, observations[name][0], observations[name][1], **limits)
        for name in ("m1", "m2", "m3")
    }
    return Calibration(cameras, provenance(rig, cameras))
