"""numpy stand-ins for the native linalg functions (branch ``linalg``), installed only where the
built module lacks them, so the servo tests run before and after that branch lands."""

from __future__ import annotations

from types import SimpleNamespace

import microvis_rs
import numpy as np
import pytest


class _Estimate(SimpleNamespace):
    def __iter__(self):
        return iter((self.matrix, self.cond, self.rank))


def estimate_jacobian(ds, dr):
    matrix = np.asarray(ds, float) @ np.linalg.pinv(np.asarray(dr, float))
    sv = np.linalg.svd(matrix, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    return _Estimate(matrix=matrix, cond=cond, rank=int(np.linalg.matrix_rank(matrix)), singular_values=sv)


def broyden_update(l, ds, dr, alpha=1.0):  # noqa: E741 (the native signature)
    matrix, ds, dr = np.asarray(l, float), np.asarray(ds, float), np.asarray(dr, float)
    return matrix + alpha * np.outer(ds - matrix @ dr, dr) / (dr @ dr)


def _h(h):
    return np.asarray(getattr(h, "matrix", h), float)


def apply_homography(h, points):
    p = np.column_stack([np.asarray(points, float), np.ones(len(points))]) @ _h(h).T
    return p[:, :2] / p[:, 2:]


def apply_homography_inverse(h, points):
    return apply_homography(np.linalg.inv(_h(h)), points)


def estimate_homography(src, dst):
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    rows = []
    for (x, y), (u, v) in zip(src, dst, strict=True):
        rows.append([x, y, 1, 0, 0, 0, -u * x, -u * y, -u])
        rows.append([0, 0, 0, x, y, 1, -v * x, -v * y, -v])
    h = np.linalg.svd(np.array(rows))[2][-1].reshape(3, 3)
    h /= h[2, 2]
    residual = np.linalg.norm(apply_homography(h, src) - dst, axis=1)
    return SimpleNamespace(
        matrix=h, rms_px=float(np.sqrt(np.mean(residual**2))), max_px=float(residual.max())
    )


STAND_INS = {
    "pinv": lambda a, rtol=None: np.linalg.pinv(np.asarray(a, float)),
    "cond": lambda a: float(np.linalg.cond(np.asarray(a, float))),
    "estimate_jacobian": estimate_jacobian,
    "broyden_update": broyden_update,
    "estimate_homography": estimate_homography,
    "apply_homography": apply_homography,
    "apply_homography_inverse": apply_homography_inverse,
}


@pytest.fixture(scope="module")
def linalg():
    """Install the stand-ins for the native names that are not built yet (for one test module)."""
    with pytest.MonkeyPatch.context() as patch:
        for name, function in STAND_INS.items():
            if not hasattr(microvis_rs, name):
                patch.setattr(microvis_rs, name, function, raising=False)
        yield microvis_rs
