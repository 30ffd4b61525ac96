//! Bindings of the side-view measurements: `Line`, `fit_line_points`, `SideView`,
//! `fit_side_view`, `focus_measure`.

use crate::convert::{ImageArg, Roi, Wrap, detached, on_pixels};
use crate::errors::Result;
use crate::features::points_xy;
use microvis_core::features::focus::{
    FocusMethod, MAX_TRUSTED_BLUR_PX, focus_measure as core_focus,
};
use microvis_core::features::line::{Line, fit_line_points as core_fit_line};
use microvis_core::features::locate::Polarity;
use microvis_core::features::side_view::{
    SideView, SideViewOptions, fit_side_view as core_fit_side_view,
};
use microvis_core::image::roi_view;
use numpy::ndarray::arr2;
use numpy::{IntoPyArray, PyArray1, PyArray2};
use pyo3::prelude::*;

fn polarity_name(p: Polarity) -> &'static str {
    match p {
        Polarity::Bright => "bright",
        _ => "dark",
    }
}

/// Two points `((x, y), (x, y))`.
type Span = ((f64, f64), (f64, f64));

/// A straight line `x cos(alpha) + y sin(alpha) = rho` (px, radians), canonical sign
/// `rho >= 0`, `alpha` in `(-pi, pi]`.
#[pyclass(frozen, name = "Line", module = "microvis_rs")]
#[derive(Clone)]
pub struct PyLine(pub Line);

#[pymethods]
impl PyLine {
    #[new]
    fn new(rho: f64, alpha: f64) -> Result<Self> {
        Ok(PyLine(Line::new(rho, alpha)?))
    }
    #[getter]
    fn rho(&self) -> f64 {
        self.0.rho
    }
    #[getter]
    fn alpha(&self) -> f64 {
        self.0.alpha
    }
    /// `(std_rho, std_alpha)`: rho about the image origin, px; alpha, rad.
    #[getter]
    fn std(&self) -> (f64, f64) {
        (self.0.std_rho, self.0.std_alpha)
    }
    /// Covariance matrix of `(rho, alpha)`.
    #[getter]
    fn cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let l = &self.0;
        arr2(&[
            [l.std_rho * l.std_rho, l.cov_rho_alpha],
            [l.cov_rho_alpha, l.std_alpha * l.std_alpha],
        ])
        .into_pyarray(py)
    }
    #[getter]
    fn inliers(&self) -> usize {
        self.0.inliers
    }
    #[getter]
    fn rms_px(&self) -> f64 {
        self.0.rms_px
    }
    /// The two extreme supporting points projected on the line, `((x, y), (x, y))`; None for a
    /// line that was given, not fitted.
    #[getter]
    fn span(&self) -> Option<Span> {
        let [a, b] = self.0.span;
        a[0].is_finite().then_some(((a[0], a[1]), (b[0], b[1])))
    }
    /// Unit normal `(cos alpha, sin alpha)`.
    #[getter]
    fn normal(&self) -> (f64, f64) {
        let [x, y] = self.0.normal();
        (x, y)
    }
    /// Unit direction `(-sin alpha, cos alpha)`.
    #[getter]
    fn direction(&self) -> (f64, f64) {
        let [x, y] = self.0.direction();
        (x, y)
    }
    /// Signed orthogonal distance of `(x, y)` in px, positive on the side away from the origin.
    fn distance(&self, x: f64, y: f64) -> f64 {
        self.0.distance(x, y)
    }
    /// The intersection `(x, y)` with `other`, or None when parallel.
    fn intersection(&self, other: &PyLine) -> Option<(f64, f64)> {
        self.0.intersection(&other.0).map(|[x, y]| (x, y))
    }
    fn __repr__(&self) -> String {
        format!(
            "Line(rho={:.6}, alpha={:.9}, std=({:.2e}, {:.2e}), inliers={})",
            self.0.rho, self.0.alpha, self.0.std_rho, self.0.std_alpha, self.0.inliers
        )
    }
}

/// Total-least-squares line through `points` (n x 2, columns x, y); `robust`: Tukey IRLS with
/// MAD-scaled weights.
#[pyfunction]
#[pyo3(signature = (points, *, robust = false))]
fn fit_line_points(py: Python<'_>, points: &Bound<'_, PyAny>, robust: bool) -> Result<PyLine> {
    let pts = points_xy("points", points)?;
    Ok(PyLine(py.detach(|| core_fit_line(&pts, robust))?))
}

/// The side view: two silhouette lines and two end-edge centres (see `fit_side_view`).
#[pyclass(frozen, name = "SideView", module = "microvis_rs")]
#[derive(Clone)]
pub struct PySideView(pub SideView);

impl PySideView {
    /// `[rho1, alpha1, rho2, alpha2, x0, y0]` (docs/conventions.md order) and their standard deviations.
    pub fn features_and_std(&self) -> ([f64; 6], [f64; 6]) {
        let s = &self.0;
        let [l0, l1] = s.lines;
        (
            [l0.rho, l0.alpha, l1.rho, l1.alpha, s.x0, s.y0],
            [
                l0.std_rho,
                l0.std_alpha,
                l1.std_rho,
                l1.std_alpha,
                s.std_x0,
                s.std_y0,
            ],
        )
    }
}

#[pymethods]
impl PySideView {
    /// The two silhouette lines, nearer the image origin first.
    #[getter]
    fn lines(&self) -> (PyLine, PyLine) {
        (PyLine(self.0.lines[0]), PyLine(self.0.lines[1]))
    }
    /// The two end-edge centres as a 2 x 2 array of rows (x, y), first along the axis first.
    #[getter]
    fn edges<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let [a, b] = self.0.edges;
        arr2(&[[a.x, a.y], [b.x, b.y]]).into_pyarray(py)
    }
    /// Standard deviations of `edges` (same layout).
    #[getter]
    fn edges_std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let [a, b] = self.0.edges;
        arr2(&[[a.std_x, a.std_y], [b.std_x, b.std_y]]).into_pyarray(py)
    }
    /// Semi-axis along the cylinder axis of the end faces' thin ellipses, px (0: flat ends).
    #[getter]
    fn bulge(&self) -> f64 {
        self.0.bulge
    }
    /// Numbers of edge points used for the two end edges.
    #[getter]
    fn edge_points(&self) -> (usize, usize) {
        (self.0.edges[0].points, self.0.edges[1].points)
    }
    #[getter]
    fn x0(&self) -> f64 {
        self.0.x0
    }
    #[getter]
    fn y0(&self) -> f64 {
        self.0.y0
    }
    /// `(std_x0, std_y0)`.
    #[getter]
    fn std_center(&self) -> (f64, f64) {
        (self.0.std_x0, self.0.std_y0)
    }
    /// `[rho1, alpha1, rho2, alpha2, x0, y0]`, the side-view part of the feature vector.
    #[getter]
    fn s<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.features_and_std().0.to_vec().into_pyarray(py)
    }
    /// Standard deviations of `s`.
    #[getter]
    fn std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.features_and_std().1.to_vec().into_pyarray(py)
    }
    /// `"dark"` (part darker than the background) or `"bright"`.
    #[getter]
    fn polarity(&self) -> &'static str {
        polarity_name(self.0.polarity)
    }
    /// Optical blur sigma of the edges, px (estimated unless given).
    #[getter]
    fn blur(&self) -> f64 {
        self.0.blur
    }
    /// Grey-level step between part and background.
    #[getter]
    fn contrast(&self) -> f64 {
        self.0.contrast
    }
    /// True when tracked from `previous`, False after a full-frame detection.
    #[getter]
    fn tracked(&self) -> bool {
        self.0.tracked
    }
    fn __repr__(&self) -> String {
        let [l0, l1] = self.0.lines;
        format!(
            "SideView(lines=[(rho={:.4}, alpha={:.6}), (rho={:.4}, alpha={:.6})], x0={:.4}, \
             y0={:.4}, tracked={})",
            l0.rho,
            l0.alpha,
            l1.rho,
            l1.alpha,
            self.0.x0,
            self.0.y0,
            if self.0.tracked { "True" } else { "False" }
        )
    }
}

/// Measures microscope 2's side view (uint8/uint16 image, `roi = (x, y, width, height)`,
/// results in full-image pixels): the two silhouette lines (`lines[0]` nearer the image origin,
/// each `rho >= 0`, `alpha` in `(-pi, pi]`) and the two end-edge centres (the centres of the end
/// faces' thin ellipses on the mid-line between the lines, i.e. the projections of the end-face
/// centres; `edges[0]` first along `u = (sin alpha0, -cos alpha0)`), from sub-pixel edge points
/// (grey-level centroids of 1-D profiles). With `previous`, tracks it in bands of `range_px`
/// and falls back to full-frame detection on loss (`tracked` tells which). `polarity`: None,
/// "dark" (part darker than the background) or "bright"; `blur_sigma`: the optical blur in px,
/// estimated when None. Raises FeatureNotFound naming what is missing.
#[pyfunction]
#[pyo3(signature = (image, roi = None, *, polarity = None, blur_sigma = None, previous = None, range_px = 4.0))]
fn fit_side_view(
    py: Python<'_>,
    image: &Bound<'_, PyAny>,
    roi: Option<Roi>,
    polarity: Option<Wrap<Polarity>>,
    blur_sigma: Option<f64>,
    previous: Option<PyRef<'_, PySideView>>,
    range_px: f64,
) -> Result<PySideView> {
    let image = ImageArg::extract("image", image)?;
    let roi = Roi::bounds(roi);
    let options = SideViewOptions {
        polarity: Wrap::or_any(polarity),
        blur_sigma,
        range_px,
    };
    let previous = previous.map(|p| p.0);
    let side = detached(
        py,
        &image,
        |view| on_pixels!(view, v => core_fit_side_view(v, roi, &options, previous.as_ref())),
    )?;
    Ok(PySideView(side))
}

/// Sharpness score of `image` (or its `roi`): larger is sharper, 0 for a constant image.
#[pyfunction]
#[pyo3(
    signature = (image, roi = None, *, method = Wrap(FocusMethod::Tenengrad)),
    text_signature = "(image, roi=None, *, method='tenengrad')"
)]
fn focus_measure(
    py: Python<'_>,
    image: &Bound<'_, PyAny>,
    roi: Option<Roi>,
    method: Wrap<FocusMethod>,
) -> Result<f64> {
    let image = ImageArg::extract("image", image)?;
    let roi = Roi::bounds(roi);
    detached(
        py,
        &image,
        |view| on_pixels!(view, v => core_focus(&roi_view(v, roi)?.0, method.0)),
    )
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyLine>()?;
    m.add_class::<PySideView>()?;
    m.add_function(wrap_pyfunction!(fit_line_points, m)?)?;
    m.add_function(wrap_pyfunction!(fit_side_view, m)?)?;
    m.add_function(wrap_pyfunction!(focus_measure, m)?)?;
    m.add("FOCUS_METHODS", FocusMethod::NAMES.to_vec())?;
    m.add("MAX_TRUSTED_BLUR_PX", MAX_TRUSTED_BLUR_PX)?;
    Ok(())
}
