"""The end faces of the scene are near-circles (a - b ~ 1 px on a ~160 px rim) with an irregular
rim (harmonics 3..8, 0.64 px RMS): the fit must converge to their semi-axes and angle, not trade
a - b against the angle. It used to end at a - b = 0.11 px with the angle 46 degrees off and both
semi-axes 0.45 px wrong (the steps in (a - b, theta) flipped the sign of a - b from one iteration
to the next); the refinement now runs on the second harmonic's Cartesian components.
"""

import math

import microvis_rs
from microvis_rs.simulation.scene import Scene

# Poses where the old fit failed (view 1, a - b = 0.95-1.02 px).
POSES = [(0.0, -0.15, 0.3, 0.0, 0.0, 0.0), (-0.7, -0.15, -0.1, 0.0, 0.0, 0.0)]


def _angle_error(a: float, b: float) -> float:
    return abs((a - b + math.pi / 2) % math.pi - math.pi / 2)


def test_irregular_near_circles_keep_their_axes_and_angle():
    scene = Scene()
    for pose in POSES:
        *_, a, b, theta = scene.ground_truth(pose)["ellipse1"]
        e = microvis_rs.fit_ellipse(scene.render(1, pose, seed=3))
        assert abs(e.a - a) < 0.03 and abs(e.b - b) < 0.03, (pose, e, (a, b))
        assert _angle_error(e.theta, theta) < 0.02, (pose, e.theta, theta)
        # The reported uncertainty covers the error the rim leaves (it is not noise-free).
        assert abs(e.a - a) < 3 * e.std[2] and abs(e.b - b) < 3 * e.std[3], (pose, e)
