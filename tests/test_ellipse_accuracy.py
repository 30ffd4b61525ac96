"""Accuracy of fit_ellipse on exactly rendered images with known ground truth (issue 3).

The goal figures are asserted; the Cramer-Rao bound of the centre (numeric Fisher information of
the pixel intensities) and the OpenCV pipelines a user would write are printed beside them
(run with ``-s`` to see the table).
"""

import cv2
import microvis_rs as mv
import numpy as np
import pytest

SIZE = 512
CONTRAST = (50.0, 200.0)  # outside, inside grey levels


def random_ellipses(n: int, seed: int) -> list[tuple[float, float, float, float, float]]:
    """Radius 80-200 px, b/a in [0.6, 0.9] (so the angle is defined), random sub-pixel centre."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a = rng.uniform(80.0, 200.0)
        b = a * rng.uniform(0.6, 0.9)
        c = SIZE / 2 + rng.uniform(-0.5, 0.5, 2)
        out.append((float(c[0]), float(c[1]), a, b, float(rng.uniform(-np.pi / 2, np.pi / 2))))
    return out


def render(e, *, blur=1.5, noise=2.0, seed=0, **kw):
    kw.setdefault("outside", CONTRAST[0])
    kw.setdefault("inside", CONTRAST[1])
    return mv.render_ellipse_image(SIZE, SIZE, e, blur_sigma=blur, noise_sigma=noise, seed=seed, **kw)


def errors(fit, truth) -> np.ndarray:
    """(dxc, dyc, da, db, dtheta) with the angle difference wrapped to (-pi/2, pi/2]."""
    d = np.array(tuple(fit), dtype=float) - np.array(truth, dtype=float)
    d[4] = (d[4] + np.pi / 2) % np.pi - np.pi / 2
    return d


def opencv_threshold(img):
    """Otsu threshold + findContours + fitEllipse, as a user would write it."""
    _, binary = cv2.threshold(img, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return mv.Ellipse.from_opencv(cv2.fitEllipse(max(contours, key=len)))


def opencv_canny(img):
    """Canny + fitEllipse on the edge pixels."""
    edges = cv2.Canny(img, 50, 150)
    pts = np.column_stack(np.nonzero(edges)[::-1]).astype(np.float32)
    return mv.Ellipse.from_opencv(cv2.fitEllipse(pts))


def centre_crb(e, *, blur=1.5, noise=2.0) -> float:
    """2-D RMS Cramer-Rao bound of the centre: Fisher information of the noise-free rendered
    intensities w.r.t. the five parameters (central differences of a 16-bit rendering, so that
    quantisation does not matter), Gaussian noise ``noise``."""
    scale = 256.0
    kw = {"outside": CONTRAST[0] * scale, "inside": CONTRAST[1] * scale, "bits": 16}
    steps = [0.02, 0.02, 0.02, 0.02, 0.02 / e[2]]
    grads = []
    for k, h in enumerate(steps):
        lo, hi = list(e), list(e)
        lo[k] -= h
        hi[k] += h
        diff = render(tuple(hi), blur=blur, noise=0.0, **kw).astype(float)
        diff -= render(tuple(lo), blur=blur, noise=0.0, **kw).astype(float)
        grads.append(diff.ravel() / (2 * h * scale))
    g = np.array(grads)
    fisher = g @ g.T / noise**2
    cov = np.linalg.inv(fisher)
    return float(np.sqrt(cov[0, 0] + cov[1, 1]))


def test_goal_accuracy_over_50_ellipses_beats_opencv():
    truths = random_ellipses(50, seed=3)
    ours, thr, canny, reported = [], [], [], []
    for k, e in enumerate(truths):
        img = render(e, seed=k)
        fit = mv.fit_ellipse(img)
        ours.append(errors(fit, e))
        reported.append(fit.std)
        thr.append(errors(opencv_threshold(img), e))
        canny.append(errors(opencv_canny(img), e))
    ours_a, thr_a, canny_a = np.array(ours), np.array(thr), np.array(canny)

    def centre_rms(d):
        return float(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2)))

    crb = np.mean([centre_crb(e) for e in truths[:3]])
    axes_rms = float(np.sqrt(np.mean(ours_a[:, 2:4] ** 2)))
    axes_bias = ours_a[:, 2:4].mean(axis=0)
    angle_rms = float(np.sqrt(np.mean(ours_a[:, 4] ** 2)))
    reported_centre = float(np.sqrt(np.mean([s[0] ** 2 + s[1] ** 2 for s in reported])))
    print(
        f"\n50 ellipses, blur 1.5, noise 2: centre RMS ours {centre_rms(ours_a):.4f} px "
        f"(CRB ~{crb:.4f}, reported std {reported_centre:.4f}), "
        f"OpenCV threshold {centre_rms(thr_a):.4f}, Canny {centre_rms(canny_a):.4f}\n"
        f"semi-axes RMS ours {axes_rms:.4f}, bias a/b ours {axes_bias[0]:+.4f}/{axes_bias[1]:+.4f}, "
        f"OpenCV threshold {thr_a[:, 2].mean():+.3f}/{thr_a[:, 3].mean():+.3f}, "
        f"Canny {canny_a[:, 2].mean():+.3f}/{canny_a[:, 3].mean():+.3f} px\n"
        f"angle RMS ours {angle_rms * 1e3:.3f} mrad, OpenCV threshold "
        f"{np.sqrt(np.mean(thr_a[:, 4] ** 2)) * 1e3:.3f} mrad"
    )
    assert centre_rms(ours_a) <= 0.005
    assert axes_rms <= 0.03
    assert np.all(np.abs(axes_bias) < 0.01)
    assert angle_rms <= 0.5e-3
    assert 3 * centre_rms(ours_a) <= centre_rms(thr_a)
    assert 3 * centre_rms(ours_a) <= centre_rms(canny_a)
    # The reported uncertainty describes the actual scatter.
    assert 0.5 < reported_centre / centre_rms(ours_a) < 2.0


CONDITIONS = {
    "blur 0.7": {"blur": 0.7},
    "blur 4": {"blur": 4.0},
    "noise 0": {"noise": 0.0},
    "noise 6": {"noise": 6.0},
    "gradient": {"gradient": (0.12, -0.08)},
    "dark target": {"inside": 40.0, "outside": 190.0},
    "16 bit": {"bits": 16, "inside": 50000.0, "outside": 12000.0, "noise": 500.0},
    "near circle": {"near_circle": True},
}


@pytest.mark.parametrize("name", CONDITIONS)
def test_conditions_stay_accurate_and_unbiased(name):
    kw = dict(CONDITIONS[name])
    near_circle = kw.pop("near_circle", False)
    errs = []
    for k, e in enumerate(random_ellipses(6, seed=11)):
        if near_circle:
            e = (e[0], e[1], e[2], e[2] * 0.995, e[4])
        errs.append(errors(mv.fit_ellipse(render(e, seed=k, **kw)), e))
    d = np.array(errs)
    centre = float(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2)))
    axes = np.abs(d[:, 2:4]).max()
    print(f"\n{name}: centre RMS {centre:.4f} px, worst semi-axis error {axes:.4f} px")
    assert centre < 0.02
    assert axes < 0.05


def test_partial_occlusion_is_rejected_by_the_robust_fit():
    errs = []
    for k, e in enumerate(random_ellipses(4, seed=5)):
        img = render(e, seed=k)
        # An occluder of background grey over a sixth of the rim (a bar across the right side).
        x0 = int(e[0] + 0.75 * min(e[2], e[3]))
        img[:, x0:] = np.uint8(CONTRAST[0])
        fit = mv.fit_ellipse(img)
        errs.append(errors(fit, e))
    d = np.array(errs)
    centre = float(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2)))
    print(f"\nocclusion: centre RMS {centre:.4f} px, worst axis {np.abs(d[:, 2:4]).max():.4f}")
    assert centre < 0.05
    assert np.abs(d[:, 2:4]).max() < 0.1


def test_irregular_rim_and_clutter():
    e = (250.3, 260.8, 150.0, 110.0, 0.4)
    img = render(e, rim_irregularity=0.3)
    # Dust: small dark and bright specks inside and outside the target.
    rng = np.random.default_rng(0)
    for _ in range(30):
        x, y = rng.integers(20, SIZE - 20, 2)
        img[y : y + 3, x : x + 3] = rng.choice([20, 240])
    fit = mv.fit_ellipse(img)
    d = errors(fit, e)
    assert np.hypot(d[0], d[1]) < 0.1
    assert np.abs(d[2:4]).max() < 0.3


def test_no_pixel_locking_over_a_sub_pixel_phase_sweep():
    """Translate the ellipse in 1/20 px steps over one pixel (noise-free): the centre error must
    not follow the phase (the S-curve of a poor peak interpolator)."""
    errs = []
    for k in range(20):
        e = (250.0 + k / 20, 256.3 + k / 40, 120.0, 90.0, 0.0)
        errs.append(errors(mv.fit_ellipse(render(e, noise=0.0)), e))
    d = np.array(errs)
    print(f"\nphase sweep: worst centre error {np.abs(d[:, :2]).max():.4f} px")
    assert np.abs(d[:, :2]).max() < 0.002
    assert np.abs(d[:, 2:4]).max() < 0.005
