"""Arrays numpy lays out unusually are read as they are, by every kind of native argument.

numpy allows zero strides (``np.atleast_2d`` of a row, ``np.broadcast_to``), strides that are not
whole elements and unaligned data (a field of a packed structured array). The bindings read
arrays in place where they can; each case must give what the contiguous copy gives. Before this
was checked, ``np.atleast_2d(row)`` (strides ``(0, 8)``) made the finiteness check read the value
after the row in memory, so PBVC intermittently refused finite pixels as "contains NaN".
"""

import microvis_rs as mv
import numpy as np
import pytest
from microvis_rs import paper
from microvis_rs.simulation.plants import CylinderPlant
from servo_fixtures import truth_calibration

PAPER_H = paper.HOMOGRAPHIES["m1"]
POINTS = np.array([[0.0, 0.0], [1.0, 0.1], [0.2, 1.0], [1.1, 1.2], [0.5, 0.4]])


def row_before_nan(values) -> np.ndarray:
    """``np.atleast_2d`` of a row that is followed in memory by NaN: shape (1, n), strides (0, 8)."""
    values = np.asarray(values, float)
    buffer = np.append(values, np.nan)
    row = np.atleast_2d(buffer[: len(values)])
    assert row.strides[0] == 0 and np.isnan(buffer[len(values)])
    return row


def packed(values) -> np.ndarray:
    """The values as a field of a packed structured array: unaligned, strides not whole elements."""
    values = np.asarray(values)
    records = np.zeros(values.shape, dtype=[("value", values.dtype), ("pad", "u1")])
    records["value"] = values
    field = records["value"]
    assert not field.flags.aligned and field.strides[-1] % field.itemsize != 0
    return field


def broadcast_rows(values, rows: int = 3) -> np.ndarray:
    """``rows`` copies of a row without copying: a zero row stride."""
    return np.broadcast_to(np.asarray(values, float), (rows, len(values)))


MATRIX_FUNCTIONS = {
    "pinv": mv.pinv,
    "cond": mv.cond,
    "singular_values": mv.singular_values,
    "apply_homography": lambda a: mv.apply_homography(PAPER_H, a),
    "apply_homography_inverse": lambda a: mv.apply_homography_inverse(PAPER_H, a),
}
LAYOUTS = {
    "atleast_2d-row-before-nan": lambda: row_before_nan([0.3, 0.7]),
    "broadcast-rows": lambda: broadcast_rows([0.3, 0.7]),
    "packed-field": lambda: packed(POINTS),
}


@pytest.mark.parametrize("name", sorted(MATRIX_FUNCTIONS))
@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_matrix_arguments_are_read_as_laid_out(name, layout):
    fn, argument = MATRIX_FUNCTIONS[name], LAYOUTS[layout]()
    np.testing.assert_array_equal(fn(argument), fn(np.array(argument)))


def test_point_sets_and_vectors_are_read_as_laid_out():
    h = mv.estimate_homography(packed(POINTS), mv.apply_homography(PAPER_H, POINTS))
    np.testing.assert_allclose(h.matrix, PAPER_H, rtol=1e-9)
    np.testing.assert_array_equal(
        mv.apply_homography(packed(PAPER_H), POINTS), mv.apply_homography(PAPER_H, POINTS)
    )
    line_points = np.array([[0.0, 0.0], [1.0, 1.1], [2.0, 1.9], [3.0, 3.05]])
    assert mv.fit_line_points(packed(line_points)).alpha == mv.fit_line_points(line_points).alpha
    rng = np.random.default_rng(0)
    ds, dr, jacobian = rng.normal(size=(4, 6)), rng.normal(size=(2, 6)), rng.normal(size=(4, 2))
    np.testing.assert_array_equal(
        mv.estimate_jacobian(packed(ds), packed(dr)).matrix, mv.estimate_jacobian(ds, dr).matrix
    )
    np.testing.assert_array_equal(
        mv.broyden_update(packed(jacobian), packed(ds[:, 0]), packed(dr[:, 0])),
        mv.broyden_update(jacobian, ds[:, 0], dr[:, 0]),
    )
    pi = mv.IncrementalPI([0.5, 0.5], [0.1, 0.1], [10.0, 10.0])
    np.testing.assert_array_equal(pi.step(packed([1.0, 2.0])), [0.6, 1.2])


def test_images_are_read_as_laid_out():
    image = np.random.default_rng(1).integers(0, 4000, (40, 50)).astype(np.uint16)
    assert mv.focus_measure(packed(image)) == mv.focus_measure(image)


def test_an_unaligned_output_array_is_refused():
    pi = mv.IncrementalPI([0.5, 0.5], [0.1, 0.1])
    out = np.frombuffer(bytearray(17), dtype=np.float64, offset=1)  # 2 values at a byte offset
    out = np.lib.stride_tricks.as_strided(out, (2,), (8,), writeable=True)
    assert not out.flags.aligned
    with pytest.raises(ValueError, match="out: expected an aligned"):
        pi.step_into([1.0, 2.0], out)


def test_pbvc_reconstruction_does_not_read_past_the_centre_arrays_truth_calibration():
    """The sighting: ellipse centres in a (2, 2) array with NaN right after it in memory (left by an
    earlier array in the same heap block); ``reconstruct`` maps ``ellipse_centres[1]`` as a row."""
    plant = CylinderPlant()
    calibration = truth_calibration(plant)
    m = plant.measure(np.zeros(6))
    buffer = np.full(5, np.nan)
    buffer[:4] = m.ellipse_centres.ravel()
    centres = buffer[:4].reshape(2, 2)
    pose = calibration.reconstruct(centres, m.edge_centres)
    np.testing.assert_array_equal(pose.p2, calibration.reconstruct(m.ellipse_centres, m.edge_centres).p2)


def test_a_refused_point_names_its_index_and_value():
    points = np.array([[1.0, 2.0], [3.0, np.nan]])
    with pytest.raises(ValueError, match=r"^points: contains NaN or infinity: point 1 of 2 is \(3, NaN\)"):
        mv.apply_homography_inverse(PAPER_H, points)
