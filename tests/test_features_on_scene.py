"""The sub-pixel features on the simulated rig's renders (``Scene``), against its exact ground truth.

Poses: the paper's start and goal (3-DOF and the 5-DOF goal with rx = 0.3, rz = -0.6 deg), pose 0
and a grid over the workspace (tx +-0.7, ty +-0.15 inside microscopes 1/3's depth of field, tz);
both targets (cylinder with the default 2 um rim irregularity, calibration sphere) and the scene's
lighting (views 1, 3 front-lit, view 2 back-lit).

Bounds (measured maxima over these poses in brackets):
- ellipse and sphere centres 0.02 px [0.008, 0.010]; radius sqrt(a b) 0.02 px [0.004, 0.007].
  The rim irregularity (harmonics 3..8, 0.64 px RMS at 322 px/mm) does not move the centre or the
  mean radius of a least-squares fit; it is why the residual RMS is ~0.6-0.75 px, not ~0.05.
- a and b separately 0.03 px [0.0096]: the end faces are near-circles (a - b ~ 1 px), fitted on the
  mean radius and the second harmonic's Cartesian components, which stay regular at a circle; theta
  is not compared (ill-defined for a near-circle).
- side-view lines rho 0.06 px [0.041], alpha 1e-4 rad [3e-5], end-edge centre 0.02 px [0.011].
"""

import itertools

import microvis_rs
import numpy as np
import pytest
from microvis_rs.simulation.scene import Scene

POSES = [
    (0.7, 0.3, 0.1, 0.0, 0.0, 0.0),  # paper start
    (-0.6, -0.1, 0.3, 0.0, 0.0, 0.0),  # paper 3-DOF goal
    (-0.6, -0.1, 0.3, 0.3, 0.0, -0.6),  # paper 5-DOF goal
    (0.0,) * 6,
]
GRID = itertools.product((-0.7, 0.0, 0.7), (-0.15, 0.15), (-0.1, 0.3))
POSES += [(tx, ty, tz, 0.0, 0.0, 0.0) for tx, ty, tz in GRID]
CENTRE_PX = 0.02
RADIUS_PX = 0.02
AXIS_PX = 0.03
MAX_RMS_PX = 1.0  # the rim irregularity alone gives 0.64 px
CYLINDER = Scene()
SPHERE = Scene(target="sphere")


@pytest.fixture(scope="module")
def renders():
    return {pose: [CYLINDER.render(v, pose, seed=3) for v in (1, 2, 3)] for pose in POSES}


def _mean_radius(a, b):
    return float(np.sqrt(a * b))


@pytest.mark.parametrize("view", [1, 3])
def test_end_face_ellipses_agree_with_the_truth(renders, view):
    for pose in POSES:
        truth = CYLINDER.ground_truth(pose)[f"ellipse{view}"]
        e = microvis_rs.fit_ellipse(renders[pose][view - 1])
        assert np.hypot(e.xc - truth[0], e.yc - truth[1]) < CENTRE_PX, (pose, e)
        assert abs(_mean_radius(e.a, e.b) - _mean_radius(truth[2], truth[3])) < RADIUS_PX, (pose, e)
        assert abs(e.a - truth[2]) < AXIS_PX and abs(e.b - truth[3]) < AXIS_PX, (pose, e)
        assert 0.3 < e.rms_px < MAX_RMS_PX, (pose, e)


@pytest.mark.parametrize("view", [1, 2, 3])
def test_calibration_sphere_agrees_with_the_truth(view):
    for pose in POSES:
        truth = SPHERE.ground_truth(pose)["sphere_ellipses"][view]
        s = microvis_rs.fit_sphere(SPHERE.render(view, pose, seed=3))
        assert np.hypot(s.xc - truth[0], s.yc - truth[1]) < CENTRE_PX, (pose, s.xc, s.yc)
        assert abs(s.radius - _mean_radius(truth[2], truth[3])) < RADIUS_PX, (pose, s.radius)


def test_side_view_agrees_with_the_truth(renders):
    for pose in POSES:
        truth = CYLINDER.ground_truth(pose)["features"][10:]
        err = np.abs(microvis_rs.fit_side_view(renders[pose][1]).s - truth)
        assert np.all(err < [0.06, 1e-4, 0.06, 1e-4, 0.02, 0.02]), (pose, err)


def _check_vector(s, pose):
    truth = CYLINDER.ground_truth(pose)["features"]
    err = np.abs(np.asarray(s) - truth)
    for k in (0, 5):  # ellipse centres, mean radii, axes
        assert np.all(err[k : k + 2] < CENTRE_PX), (pose, err)
        assert abs(_mean_radius(s[k + 2], s[k + 3]) - _mean_radius(truth[k + 2], truth[k + 3])) < RADIUS_PX
        assert np.all(err[k + 2 : k + 4] < AXIS_PX), (pose, err)
    assert np.all(err[10:] < [0.06, 1e-4, 0.06, 1e-4, 0.02, 0.02]), (pose, err)


def test_measure_features_agrees_with_the_truth(renders):
    for pose in POSES:
        _check_vector(microvis_rs.measure_features(*renders[pose]).s, pose)


def _track(tracker, fractions, seed):
    start, goal = np.array(POSES[0]), np.array(POSES[2])
    results = []
    for k, f in enumerate(fractions):
        pose = tuple(start + f * (goal - start))
        features = tracker.update(*(CYLINDER.render(v, pose, seed=seed + k) for v in (1, 2, 3)))
        _check_vector(features.s, pose)
        results.append(features.reacquired)
    return results


def test_tracking_follows_the_start_to_goal_path():
    tracker = microvis_rs.FeatureTracker()
    # Whole path in 12 steps of ~0.11 mm (~35 px in views 1/3, beyond the 4 px band): every frame
    # is measured (re-acquired by a full search where the band lost it) and agrees with the truth.
    _track(tracker, np.linspace(0.0, 1.0, 13), seed=10)
    # Servo-sized steps (1/400 of the path: ~1 px in views 1/3) near the start and the goal:
    # tracked in the bands, never lost.
    for f0 in (0.0, 0.97):
        tracker.reset()
        reacquired = _track(tracker, f0 + np.arange(8) / 400, seed=40)
        assert reacquired[0] == (True, True, True)
        assert all(r == (False, False, False) for r in reacquired[1:]), reacquired
