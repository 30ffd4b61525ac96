"""The run figures' elements: tolerance lines, the paper's final pose, rotations on their own axis."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.ticker import MaxNLocator
from microvis_rs.experiments.figures import gains_text, paper_final_error, pose_error_axes
from microvis_rs.experiments.paper_experiments import EXPERIMENTS
from microvis_rs.experiments.report import REPORTED_FINAL

DOFS = ["tx", "ty", "tz", "rx", "rz"]


def entry(name: str) -> dict:
    return {"name": name, "dofs": list(EXPERIMENTS[name].dofs), "reported_final": REPORTED_FINAL[name]}


def test_the_paper_final_error_is_its_pose_minus_the_goal_at_its_step():
    ((step, error),) = paper_final_error(entry("ibvc-5dof"))
    assert step == EXPERIMENTS["ibvc-5dof"].reported_steps - 1
    goal = np.asarray(EXPERIMENTS["ibvc-5dof"].goal)[[0, 1, 2, 3, 5]]
    np.testing.assert_allclose(error, np.array([-0.591, -0.095, 0.29, 0.294, -0.602]) - goal)
    pushes = paper_final_error(entry("pbvc-3dof-disturbance"))
    assert [s for s, _ in pushes] == [None, None] and len(pushes[1][1]) == 3


def test_pose_errors_draw_rotations_in_degrees_on_their_own_axis_with_tolerances_and_pushes():
    fig, ax = plt.subplots()
    steps = np.arange(12)
    error = np.column_stack([np.geomspace(1.0, 1e-3, 12)] * 3 + [np.geomspace(0.3, 1e-3, 12)] * 2)
    stop = {"translation_um": 15.0, "rotation_deg": 0.02}
    pose_error_axes(ax, steps, error, DOFS, stop, paper_final_error(entry("ibvc-5dof")), pushes=[5])
    (right,) = [a for a in fig.axes if a is not ax]
    assert right.get_ylabel() == "rotation (deg)" and ax.get_ylabel() == "translation (um)"
    curves = {line.get_label(): line for a in (ax, right) for line in a.get_lines()}
    np.testing.assert_allclose(curves["tx (um)"].get_ydata(), error[:, 0] * 1e3)
    assert curves["rz (deg)"] in right.get_lines()
    np.testing.assert_allclose(curves["rz (deg)"].get_ydata(), error[:, 4])
    levels = sorted(float(line.get_ydata()[0]) for line in ax.get_lines() if len(line.get_ydata()) == 2)
    assert -15.0 in levels and 15.0 in levels  # the stop band, translations
    levels = sorted(float(line.get_ydata()[0]) for line in right.get_lines() if len(line.get_ydata()) == 2)
    assert levels == [-0.02, 0.02]
    stars = [line for a in (ax, right) for line in a.get_lines() if line.get_marker() == "*"]
    assert len(stars) == 5 and {float(s.get_xdata()[0]) for s in stars} == {9.0}
    pushes = [line for line in ax.get_lines() if line.get_label() == "push"]
    assert len(pushes) == 1 and float(pushes[0].get_xdata()[0]) == 4.5
    assert isinstance(ax.xaxis.get_major_locator(), MaxNLocator)
    assert ax.get_legend() is not None and ax.get_legend().get_bbox_to_anchor().y0 < ax.bbox.y0
    plt.close(fig)


@pytest.mark.parametrize(
    ("kp", "ki", "says"),
    [
        ([-0.0032] * 3, [0.997] * 3, "deadbeat for an exact model), and the small negative Kp"),
        ([0.08] * 3, [0.56] * 3, "~56 % of the remaining error, and Kp adds the error's last change"),
    ],
)
def test_the_gains_are_explained_in_one_line(kp, ki, says):
    text = gains_text(kp, ki)
    assert says in text and "\n" not in text
