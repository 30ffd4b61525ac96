//! Bindings of `microvis_core::linalg`: pinv / cond / singular values, the Jacobian estimate and
//! its Broyden update, homographies.
//!
//! Matrices up to 16 x 6 are decomposed on the calling thread without releasing the GIL: the work
//! takes about a microsecond, and re-acquiring the GIL behind another thread could cost a whole
//! switch interval (5 ms) in the control loop. Larger work runs detached.

use microvis_core::linalg::homography::{self, Homography};
use microvis_core::linalg::{self, JacobianEstimate, MatrixRef, Svd, Svd16};
use nalgebra::{DMatrix, Dyn, Matrix3};
use numpy::ndarray::{Array1, Array2};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyIndexError;
use pyo3::prelude::*;
use pyo3::types::{PyIterator, PyTuple};

use crate::convert::{in_place_readable, matrix_f64, matrix_to_numpy, vector_f64};
use crate::errors::Result;

/// Point sets at least this long are mapped with the GIL released.
const DETACH_MIN_POINTS: usize = 4096;

/// A matrix argument: a float64 ndarray read in place (aligned, positive strides in whole
/// elements), or a converted copy of anything else (other dtypes, lists, zero or negative strides).
///
/// Zero strides are copied because nalgebra's strided iterator (behind the finiteness check,
/// sums and norms) mis-steps through a zero row stride: it skips the first element and reads the
/// one past the view. `np.atleast_2d(row)` is such a `(1, 2)` array with strides `(0, 8)`, so the
/// check read whatever followed the row in memory and intermittently refused finite points as NaN.
enum MatrixArg<'py> {
    Numpy(PyReadonlyArray2<'py, f64>),
    Owned(DMatrix<f64>),
}

impl<'py> MatrixArg<'py> {
    fn new(what: &str, obj: &Bound<'py, PyAny>) -> Result<Self> {
        if let Ok(array) = obj.extract::<PyReadonlyArray2<'py, f64>>()
            && in_place_readable(&array)
            && array.strides().iter().all(|&stride| stride > 0)
            && array.try_as_matrix::<Dyn, Dyn, Dyn, Dyn>().is_some()
        {
            return Ok(MatrixArg::Numpy(array));
        }
        Ok(MatrixArg::Owned(matrix_f64(what, obj)?))
    }

    fn view(&self) -> MatrixRef<'_> {
        match self {
            MatrixArg::Numpy(array) => array
                .try_as_matrix()
                .expect("strides were checked in MatrixArg::new"),
            MatrixArg::Owned(matrix) => matrix.into(),
        }
    }
}

/// A fresh C-contiguous `rows x cols` float64 array filled by `fill` (row-major).
fn new_array<'py>(
    py: Python<'py>,
    rows: usize,
    cols: usize,
    fill: impl FnOnce(&mut [f64]) -> Result<()>,
) -> Result<Bound<'py, PyArray2<f64>>> {
    // SAFETY: the array is new and not yet visible to Python; `fill` writes every element
    // (an error drops the array unseen).
    let array = unsafe { PyArray2::<f64>::new(py, [rows, cols], false) };
    let values = unsafe { array.as_slice_mut() }.expect("a new array is contiguous");
    fill(values)?;
    Ok(array)
}

/// Marks a result array read-only, so the frozen result objects stay what they were computed as.
fn readonly(array: &Bound<'_, PyAny>) -> PyResult<()> {
    array.getattr("flags")?.setattr("writeable", false)
}

/// The pseudo-inverse and the condition number of `a` from one decomposition.
fn pinv_and_cond<'py>(
    py: Python<'py>,
    a: MatrixRef<'_>,
    rtol: Option<f64>,
) -> Result<(Bound<'py, PyArray2<f64>>, f64)> {
    let (rows, cols) = a.shape();
    if Svd16::fits(rows, cols) {
        let svd = Svd::new("a", a, true)?;
        let out = new_array(py, cols, rows, |out| Ok(svd.pinv_into(rtol, out)?))?;
        return Ok((out, svd.cond()));
    }
    let (values, cond) = py.detach(|| {
        let svd = Svd::new("a", a, true)?;
        let mut values = vec![0.0; rows * cols];
        svd.pinv_into(rtol, &mut values)?;
        Ok::<_, microvis_core::CoreError>((values, svd.cond()))
    })?;
    let array = Array2::from_shape_vec((cols, rows), values).expect("pinv has cols x rows values");
    Ok((array.into_pyarray(py), cond))
}

/// Singular values only (no vectors), detached when the matrix is large.
fn decompose(py: Python<'_>, what: &str, a: MatrixRef<'_>) -> Result<Svd> {
    let (rows, cols) = a.shape();
    Ok(if Svd16::fits(rows, cols) {
        Svd::new(what, a, false)
    } else {
        py.detach(|| Svd::new(what, a, false))
    }?)
}

/// Moore-Penrose pseudo-inverse, as `numpy.linalg.pinv(a)`: singular values `<= rtol * s_max` are
/// dropped (`rtol=None`: numpy's default call, 1e-15).
#[pyfunction]
#[pyo3(signature = (a, rtol = None))]
fn pinv<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    rtol: Option<f64>,
) -> Result<Bound<'py, PyArray2<f64>>> {
    let a = MatrixArg::new("a", a)?;
    Ok(pinv_and_cond(py, a.view(), rtol)?.0)
}

/// 2-norm condition number `s_max / s_min`, as `numpy.linalg.cond(a)` (inf when singular).
#[pyfunction]
fn cond(py: Python<'_>, a: &Bound<'_, PyAny>) -> Result<f64> {
    let a = MatrixArg::new("a", a)?;
    Ok(decompose(py, "a", a.view())?.cond())
}

/// `(pinv(a, rtol), cond(a))` from one SVD: what the servo needs every step.
#[pyfunction]
#[pyo3(signature = (a, rtol = None))]
fn pinv_cond<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    rtol: Option<f64>,
) -> Result<(Bound<'py, PyArray2<f64>>, f64)> {
    let a = MatrixArg::new("a", a)?;
    pinv_and_cond(py, a.view(), rtol)
}

/// Singular values of `a`, descending (`numpy.linalg.svd(a, compute_uv=False)`).
#[pyfunction]
fn singular_values<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
) -> Result<Bound<'py, PyArray1<f64>>> {
    let a = MatrixArg::new("a", a)?;
    let svd = decompose(py, "a", a.view())?;
    Ok(PyArray1::from_slice(py, svd.singular_values()))
}

/// `L = dS dR^+` (paper eq. 13) with its condition number, rank and singular values. Unpacks as
/// `L, cond, rank = estimate_jacobian(ds, dr)`.
#[pyclass(frozen, get_all, name = "JacobianEstimate", module = "microvis_rs")]
struct PyJacobianEstimate {
    matrix: Py<PyArray2<f64>>,
    cond: f64,
    rank: usize,
    singular_values: Py<PyArray1<f64>>,
}

impl PyJacobianEstimate {
    fn fields<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(
            py,
            [
                self.matrix.clone_ref(py).into_any(),
                self.cond.into_pyobject(py)?.into_any().unbind(),
                self.rank.into_pyobject(py)?.into_any().unbind(),
            ],
        )
    }
}

#[pymethods]
impl PyJacobianEstimate {
    fn __iter__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyIterator>> {
        self.fields(py)?.try_iter()
    }

    fn __len__(&self) -> usize {
        3
    }

    fn __getitem__<'py>(&self, py: Python<'py>, index: isize) -> PyResult<Bound<'py, PyAny>> {
        let position = if index < 0 { index + 3 } else { index };
        if !(0..3).contains(&position) {
            return Err(PyIndexError::new_err(format!(
                "JacobianEstimate index {index} out of range: it unpacks as (matrix, cond, rank)"
            )));
        }
        self.fields(py)?.get_item(position as usize)
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        let shape = self.matrix.bind(py).shape().to_vec();
        let (m, k) = (shape[0], shape[1]);
        format!(
            "JacobianEstimate(matrix=<{m}x{k}>, cond={:e}, rank={})",
            self.cond, self.rank
        )
    }
}

/// `L = dS dR^+` (paper eq. 13) from `n` exploratory motions: `ds` is `m x n` (feature changes,
/// one column per motion), `dr` is `k x n` (the robot motions), `n >= k`.
#[pyfunction]
fn estimate_jacobian(
    py: Python<'_>,
    ds: &Bound<'_, PyAny>,
    dr: &Bound<'_, PyAny>,
) -> Result<PyJacobianEstimate> {
    let (ds, dr) = (MatrixArg::new("ds", ds)?, MatrixArg::new("dr", dr)?);
    let (ds, dr) = (ds.view(), dr.view());
    let JacobianEstimate {
        matrix,
        cond,
        rank,
        singular_values,
    } = py.detach(|| linalg::estimate_jacobian(ds, dr))?;
    let matrix = matrix_to_numpy(py, &matrix);
    readonly(matrix.as_any())?;
    let singular_values = Array1::from(singular_values).into_pyarray(py);
    readonly(singular_values.as_any())?;
    Ok(PyJacobianEstimate {
        matrix: matrix.unbind(),
        cond,
        rank,
        singular_values: singular_values.unbind(),
    })
}

/// Broyden's rank-one update `L + alpha (ds - L dr) dr^T / (dr^T dr)`, as a new array.
#[pyfunction]
#[pyo3(signature = (l, ds, dr, alpha = 1.0))]
fn broyden_update<'py>(
    py: Python<'py>,
    l: &Bound<'py, PyAny>,
    ds: &Bound<'py, PyAny>,
    dr: &Bound<'py, PyAny>,
    alpha: f64,
) -> Result<Bound<'py, PyArray2<f64>>> {
    let l = MatrixArg::new("l", l)?;
    let (ds, dr) = (vector_f64("ds", ds)?, vector_f64("dr", dr)?);
    let updated = linalg::broyden_update(l.view(), &ds, &dr, alpha)?;
    Ok(matrix_to_numpy(py, &updated))
}

/// A fitted homography `dst ~ H src` (normalised DLT + Levenberg-Marquardt).
#[pyclass(frozen, get_all, name = "Homography", module = "microvis_rs")]
struct PyHomography {
    matrix: Py<PyArray2<f64>>,
    rms_px: f64,
    max_px: f64,
    iterations: usize,
}

#[pymethods]
impl PyHomography {
    fn __repr__(&self) -> String {
        format!(
            "Homography(rms_px={:.4}, max_px={:.4}, iterations={})",
            self.rms_px, self.max_px, self.iterations
        )
    }
}

/// The homography `dst ~ H src` from n >= 4 point pairs (n x 2 each).
#[pyfunction]
fn estimate_homography(
    py: Python<'_>,
    src: &Bound<'_, PyAny>,
    dst: &Bound<'_, PyAny>,
) -> Result<PyHomography> {
    let (src, dst) = (MatrixArg::new("src", src)?, MatrixArg::new("dst", dst)?);
    let (src, dst) = (src.view(), dst.view());
    let Homography {
        matrix: h,
        rms_px,
        max_px,
        iterations,
    } = py.detach(|| homography::estimate_homography(src, dst))?;
    let matrix = new_array(py, 3, 3, |out| {
        out.iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = h[(i / 3, i % 3)]);
        Ok(())
    })?;
    readonly(matrix.as_any())?;
    Ok(PyHomography {
        matrix: matrix.unbind(),
        rms_px,
        max_px,
        iterations,
    })
}

/// `h` as a checked 3 x 3 matrix: a `Homography` (its `matrix`) or any 3 x 3 array-like.
fn homography_arg(h: &Bound<'_, PyAny>) -> Result<Matrix3<f64>> {
    let fitted = h.cast::<PyHomography>().ok();
    let h = fitted.map_or(h, |fitted| fitted.get().matrix.bind(h.py()).as_any());
    let matrix = MatrixArg::new("h", h)?;
    Ok(homography::homography_matrix("h", matrix.view())?)
}

fn map_points<'py>(
    py: Python<'py>,
    h: Matrix3<f64>,
    points: &Bound<'py, PyAny>,
) -> Result<Bound<'py, PyArray2<f64>>> {
    let points = MatrixArg::new("points", points)?;
    let points = points.view();
    let n = points.nrows();
    new_array(py, n, points.ncols(), |out| {
        if n >= DETACH_MIN_POINTS {
            Ok(py.detach(|| homography::apply_into(&h, points, out))?)
        } else {
            Ok(homography::apply_into(&h, points, out)?)
        }
    })
}

/// Maps the `n x 2` `points` through `h` (a `Homography` or a 3 x 3 matrix).
#[pyfunction]
fn apply_homography<'py>(
    py: Python<'py>,
    h: &Bound<'py, PyAny>,
    points: &Bound<'py, PyAny>,
) -> Result<Bound<'py, PyArray2<f64>>> {
    map_points(py, homography_arg(h)?, points)
}

/// Maps the `n x 2` `points` through the inverse of `h`.
#[pyfunction]
fn apply_homography_inverse<'py>(
    py: Python<'py>,
    h: &Bound<'py, PyAny>,
    points: &Bound<'py, PyAny>,
) -> Result<Bound<'py, PyArray2<f64>>> {
    let inverse = homography::inverse(&homography_arg(h)?)?;
    map_points(py, inverse, points)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(pinv, m)?)?;
    m.add_function(wrap_pyfunction!(cond, m)?)?;
    m.add_function(wrap_pyfunction!(pinv_cond, m)?)?;
    m.add_function(wrap_pyfunction!(singular_values, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_jacobian, m)?)?;
    m.add_function(wrap_pyfunction!(broyden_update, m)?)?;
    m.add_function(wrap_pyfunction!(estimate_homography, m)?)?;
    m.add_function(wrap_pyfunction!(apply_homography, m)?)?;
    m.add_function(wrap_pyfunction!(apply_homography_inverse, m)?)?;
    m.add_class::<PyJacobianEstimate>()?;
    m.add_class::<PyHomography>()?;
    Ok(())
}
