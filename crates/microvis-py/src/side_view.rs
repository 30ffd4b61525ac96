//! Bindings of the side-view measurements: `Line`, `fit_line_points`, `SideView`,
//! `fit_side_view`, `focus_measure`, the 16-feature vector (`Features`, `measure_features`,
//! `FeatureTracker`).

use crate::convert::{AnyView, ImageArg, detached, matrix_f64, roi_arg};
use crate::errors::to_pyerr;
use crate::features::PyEllipse;
use microvis_core::features::ellipse_track::{EllipseParams, roi_view};
use microvis_core::features::focus::{FocusMethod, focus_measure as core_focus};
use microvis_core::features::line::{Line, fit_line_points as core_fit_line};
use microvis_core::features::locate::Polarity;
use microvis_core::features::side_view::{
    SideView, SideViewOptions, fit_side_view as core_fit_side_view,
};
use microvis_core::features::vector::{
    FEATURE_NAMES, FeatureOptions, FeatureTracker, Features,
    measure_features as core_measure_features,
};
use microvis_core::image::{ImageView, Pixel};
use microvis_core::{CoreError, CoreResult};
use numpy::ndarray::arr2;
use numpy::{IntoPyArray, PyArray1, PyArray2};
use pyo3::exceptions::PyKeyError;
use pyo3::prelude::*;
use std::sync::Mutex;

fn polarity_name(p: Polarity) -> &'static str {
    match p {
        Polarity::Bright => "bright",
        _ => "dark",
    }
}

/// A straight line `x cos(alpha) + y sin(alpha) = rho` (px, radians), canonical sign
/// `rho >= 0`, `alpha` in `(-pi, pi]`.
#[pyclass(frozen, name = "Line", module = "microvis_rs")]
#[derive(Clone)]
pub struct PyLine(pub Line);

#[pymethods]
impl PyLine {
    #[new]
    fn new(rho: f64, alpha: f64) -> PyResult<Self> {
        Line::new(rho, alpha).map(PyLine).map_err(to_pyerr)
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
    #[allow(clippy::type_complexity)]
    fn span(&self) -> Option<((f64, f64), (f64, f64))> {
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
fn fit_line_points(py: Python<'_>, points: &Bound<'_, PyAny>, robust: bool) -> PyResult<PyLine> {
    let m = matrix_f64("points", points)?;
    if m.ncols() != 2 {
        return Err(to_pyerr(CoreError::shape(
            "points",
            "an (n, 2) array of (x, y)",
            format!("({}, {})", m.nrows(), m.ncols()),
        )));
    }
    let pts: Vec<[f64; 2]> = (0..m.nrows()).map(|i| [m[(i, 0)], m[(i, 1)]]).collect();
    py.detach(|| core_fit_line(&pts, robust))
        .map(PyLine)
        .map_err(to_pyerr)
}

/// The side view: two silhouette lines and two end-edge centres (see `fit_side_view`).
#[pyclass(frozen, name = "SideView", module = "microvis_rs")]
#[derive(Clone)]
pub struct PySideView(pub SideView);

impl PySideView {
    /// `[rho1, alpha1, rho2, alpha2, x0, y0]` (CONVENTIONS order) and their standard deviations.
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

pub fn side_view_options(
    polarity: Option<&str>,
    blur_sigma: Option<f64>,
    range_px: f64,
) -> PyResult<SideViewOptions> {
    Ok(SideViewOptions {
        polarity: Polarity::parse(polarity).map_err(to_pyerr)?,
        blur_sigma,
        range_px,
    })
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
#[allow(clippy::too_many_arguments)]
fn fit_side_view(
    py: Python<'_>,
    image: &Bound<'_, PyAny>,
    roi: Option<(i64, i64, i64, i64)>,
    polarity: Option<&str>,
    blur_sigma: Option<f64>,
    previous: Option<PyRef<'_, PySideView>>,
    range_px: f64,
) -> PyResult<PySideView> {
    let image = ImageArg::extract("image", image)?;
    let roi = roi_arg(roi)?.map(|r| [r.x, r.y, r.width, r.height]);
    let options = side_view_options(polarity, blur_sigma, range_px)?;
    let previous = previous.map(|p| p.0);
    detached(py, &image, |view| match view {
        AnyView::U8(v) => core_fit_side_view(v, roi, &options, previous.as_ref()),
        AnyView::U16(v) => core_fit_side_view(v, roi, &options, previous.as_ref()),
    })
    .map(PySideView)
}

/// Sharpness score of `image` (or its `roi`): larger is sharper, 0 for a constant image.
#[pyfunction]
#[pyo3(signature = (image, roi = None, *, method = "tenengrad"))]
fn focus_measure(
    py: Python<'_>,
    image: &Bound<'_, PyAny>,
    roi: Option<(i64, i64, i64, i64)>,
    method: &str,
) -> PyResult<f64> {
    let image = ImageArg::extract("image", image)?;
    let roi = roi_arg(roi)?.map(|r| [r.x, r.y, r.width, r.height]);
    let method = FocusMethod::parse(method).map_err(to_pyerr)?;
    fn on<T: Pixel>(
        v: &ImageView<'_, T>,
        roi: Option<[usize; 4]>,
        m: FocusMethod,
    ) -> CoreResult<f64> {
        core_focus(&roi_view(v, roi)?.0, m)
    }
    detached(py, &image, |view| match view {
        AnyView::U8(v) => on(v, roi, method),
        AnyView::U16(v) => on(v, roi, method),
    })
}

/// The 16 features of eq. 11 from the three views, with their standard deviations and parts.
#[pyclass(frozen, name = "Features", module = "microvis_rs")]
#[derive(Clone)]
pub struct PyFeatures(pub Features);

#[pymethods]
impl PyFeatures {
    /// `[x1, y1, a1, b1, theta1, x2, y2, a2, b2, theta2, rho1, alpha1, rho2, alpha2, x0, y0]`.
    #[getter]
    fn s<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.0.vector().to_vec().into_pyarray(py)
    }
    /// Standard deviations of `s`.
    #[getter]
    fn std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.0.std().to_vec().into_pyarray(py)
    }
    /// The names of the entries of `s` (`FEATURE_NAMES`).
    #[getter]
    fn names(&self) -> Vec<&'static str> {
        FEATURE_NAMES.to_vec()
    }
    /// The end-face ellipse of microscope 1.
    #[getter]
    fn ellipse1(&self) -> PyEllipse {
        PyEllipse(self.0.ellipses[0].fit)
    }
    /// The end-face ellipse of microscope 3.
    #[getter]
    fn ellipse2(&self) -> PyEllipse {
        PyEllipse(self.0.ellipses[1].fit)
    }
    /// Microscope 2's side view (both lines and both end-edge centres).
    #[getter]
    fn side(&self) -> PySideView {
        PySideView(self.0.side)
    }
    /// Per view (1, 2, 3): True when searched over the whole frame instead of tracked.
    #[getter]
    fn reacquired(&self) -> (bool, bool, bool) {
        let [a, b, c] = self.0.reacquired;
        (a, b, c)
    }
    /// The feature called `name` (one of `FEATURE_NAMES`).
    fn __getitem__(&self, name: &str) -> PyResult<f64> {
        FEATURE_NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| self.0.vector()[i])
            .ok_or_else(|| {
                PyKeyError::new_err(format!(
                    "{name:?}: not a feature, expected one of {FEATURE_NAMES:?}"
                ))
            })
    }
    fn __len__(&self) -> usize {
        FEATURE_NAMES.len()
    }
    fn __repr__(&self) -> String {
        let s = self.0.vector();
        let body: Vec<String> = FEATURE_NAMES
            .iter()
            .zip(s)
            .map(|(n, v)| format!("{n}={v:.4}"))
            .collect();
        format!("Features({})", body.join(", "))
    }
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn feature_options(
    rois: [Option<(i64, i64, i64, i64)>; 3],
    polarities: [Option<&str>; 3],
    blur_sigma: Option<f64>,
    range_px: f64,
    parallel: bool,
) -> PyResult<FeatureOptions> {
    let mut roi = [None; 3];
    for (r, given) in roi.iter_mut().zip(rois) {
        *r = roi_arg(given)?.map(|r| [r.x, r.y, r.width, r.height]);
    }
    let ellipse = |p: Option<&str>| -> PyResult<EllipseParams> {
        let params = EllipseParams {
            polarity: Polarity::parse(p).map_err(to_pyerr)?,
            blur_sigma,
            ..EllipseParams::default()
        };
        params.validate().map_err(to_pyerr)?;
        Ok(params)
    };
    Ok(FeatureOptions {
        ellipse: [ellipse(polarities[0])?, ellipse(polarities[2])?],
        side: side_view_options(polarities[1], blur_sigma, range_px)?,
        rois: roi,
        ellipse_range_px: range_px,
        parallel,
    })
}

/// Runs `f` on the three images' views with the GIL released.
fn detached3<R: Send>(
    py: Python<'_>,
    images: [&Bound<'_, PyAny>; 3],
    f: impl FnOnce([&AnyView<'_>; 3]) -> CoreResult<R> + Send,
) -> PyResult<R> {
    let args = [
        ImageArg::extract("img1", images[0])?,
        ImageArg::extract("img2", images[1])?,
        ImageArg::extract("img3", images[2])?,
    ];
    let pixels = args.each_ref().map(|a| a.pixels());
    let mut views = Vec::with_capacity(3);
    for p in &pixels {
        views.push(p.view().map_err(to_pyerr)?);
    }
    py.detach(|| f([&views[0], &views[1], &views[2]]))
        .map_err(to_pyerr)
}

/// The 16-element feature vector from microscopes 1, 2, 3 (`img1`, `img2`, `img3`); with
/// `previous`, each view is tracked from it (full-frame search on loss).
#[pyfunction]
#[pyo3(signature = (img1, img2, img3, *, previous = None, roi1 = None, roi2 = None, roi3 = None, polarity1 = None, polarity2 = None, polarity3 = None, blur_sigma = None, range_px = 4.0, parallel = true))]
#[allow(clippy::too_many_arguments)]
fn measure_features(
    py: Python<'_>,
    img1: &Bound<'_, PyAny>,
    img2: &Bound<'_, PyAny>,
    img3: &Bound<'_, PyAny>,
    previous: Option<PyRef<'_, PyFeatures>>,
    roi1: Option<(i64, i64, i64, i64)>,
    roi2: Option<(i64, i64, i64, i64)>,
    roi3: Option<(i64, i64, i64, i64)>,
    polarity1: Option<&str>,
    polarity2: Option<&str>,
    polarity3: Option<&str>,
    blur_sigma: Option<f64>,
    range_px: f64,
    parallel: bool,
) -> PyResult<PyFeatures> {
    let options = feature_options(
        [roi1, roi2, roi3],
        [polarity1, polarity2, polarity3],
        blur_sigma,
        range_px,
        parallel,
    )?;
    let previous = previous.map(|p| p.0);
    detached3(py, [img1, img2, img3], |views| {
        core_measure_features(views, &options, previous.as_ref())
    })
    .map(PyFeatures)
}

/// Tracks the three views from one `update(img1, img2, img3)` to the next (the control loop's
/// path): narrow bands around the last result, full-frame search at the start, after `reset()`
/// and on loss.
#[pyclass(frozen, name = "FeatureTracker", module = "microvis_rs")]
pub struct PyFeatureTracker {
    inner: Mutex<(FeatureTracker, Option<Features>)>,
}

#[pymethods]
impl PyFeatureTracker {
    #[new]
    #[pyo3(signature = (*, roi1 = None, roi2 = None, roi3 = None, polarity1 = None, polarity2 = None, polarity3 = None, blur_sigma = None, range_px = 4.0, parallel = true))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        roi1: Option<(i64, i64, i64, i64)>,
        roi2: Option<(i64, i64, i64, i64)>,
        roi3: Option<(i64, i64, i64, i64)>,
        polarity1: Option<&str>,
        polarity2: Option<&str>,
        polarity3: Option<&str>,
        blur_sigma: Option<f64>,
        range_px: f64,
        parallel: bool,
    ) -> PyResult<Self> {
        let options = feature_options(
            [roi1, roi2, roi3],
            [polarity1, polarity2, polarity3],
            blur_sigma,
            range_px,
            parallel,
        )?;
        let tracker = FeatureTracker::new(&options).map_err(to_pyerr)?;
        Ok(Self {
            inner: Mutex::new((tracker, None)),
        })
    }

    fn update(
        &self,
        py: Python<'_>,
        img1: &Bound<'_, PyAny>,
        img2: &Bound<'_, PyAny>,
        img3: &Bound<'_, PyAny>,
    ) -> PyResult<PyFeatures> {
        detached3(py, [img1, img2, img3], |views| {
            let mut guard = self
                .inner
                .lock()
                .map_err(|_| CoreError::NotConverged("tracker poisoned by a panic".into()))?;
            let features = guard.0.update(views)?;
            guard.1 = Some(features);
            Ok(features)
        })
        .map(PyFeatures)
    }

    /// Forgets the targets: the next update searches the whole frames.
    fn reset(&self) {
        if let Ok(mut g) = self.inner.lock() {
            g.0.reset();
            g.1 = None;
        }
    }

    /// The last features measured, or None.
    #[getter]
    fn last(&self) -> Option<PyFeatures> {
        self.inner.lock().ok()?.1.map(PyFeatures)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyFeatures>()?;
    m.add_class::<PyFeatureTracker>()?;
    m.add_function(wrap_pyfunction!(measure_features, m)?)?;
    m.add("FEATURE_NAMES", FEATURE_NAMES.to_vec())?;
    m.add_class::<PyLine>()?;
    m.add_class::<PySideView>()?;
    m.add_function(wrap_pyfunction!(fit_line_points, m)?)?;
    m.add_function(wrap_pyfunction!(fit_side_view, m)?)?;
    m.add_function(wrap_pyfunction!(focus_measure, m)?)?;
    m.add("FOCUS_METHODS", FocusMethod::NAMES.to_vec())?;
    Ok(())
}
