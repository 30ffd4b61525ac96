//! Bindings of the side-view measurements: `Line`, `fit_line_points`, `SideView`,
//! `fit_side_view`, `focus_measure`.

use crate::convert::{ImageArg, NdArray, Roi, Wrap, detached, on_pixels, points_xy};
use crate::errors::Result;
use microvis_core::features::focus::{
    FocusMethod, MAX_TRUSTED_BLUR_PX, focus_measure as core_focus,
};
use microvis_core::features::line::{Line, fit_line_points as core_fit_line};
use microvis_core::features::locate::Polarity;
use microvis_core::features::side_view::{
    SideView, SideViewOptions, fit_side_view as core_fit_side_view,
};
use microvis_core::image::roi_view;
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
/// `rho >= 0`, `alpha` in `(-pi, pi]`. The core's line stays alongside its Python fields (not
/// `get_all`, which would expose it too) for `distance` and `intersection`.
#[pyclass(frozen, name = "Line", module = "microvis_rs")]
#[derive(Clone)]
pub struct PyLine {
    line: Line,
    #[pyo3(get)]
    rho: f64,
    #[pyo3(get)]
    alpha: f64,
    /// `(std_rho, std_alpha)`: rho about the image origin, px; alpha, rad.
    #[pyo3(get)]
    std: (f64, f64),
    /// Covariance matrix of `(rho, alpha)`.
    #[pyo3(get)]
    cov: NdArray<[[f64; 2]; 2]>,
    #[pyo3(get)]
    inliers: usize,
    #[pyo3(get)]
    rms_px: f64,
    /// The two extreme supporting points projected on the line, `((x, y), (x, y))`; None for a
    /// line that was given, not fitted.
    #[pyo3(get)]
    span: Option<Span>,
    /// Unit normal `(cos alpha, sin alpha)`.
    #[pyo3(get)]
    normal: (f64, f64),
    /// Unit direction `(-sin alpha, cos alpha)`.
    #[pyo3(get)]
    direction: (f64, f64),
}

impl From<Line> for PyLine {
    fn from(line: Line) -> Self {
        let [a, b] = line.span;
        let ([nx, ny], [dx, dy]) = (line.normal(), line.direction());
        PyLine {
            line,
            rho: line.rho,
            alpha: line.alpha,
            std: (line.std_rho, line.std_alpha),
            cov: NdArray([
                [line.std_rho * line.std_rho, line.cov_rho_alpha],
                [line.cov_rho_alpha, line.std_alpha * line.std_alpha],
            ]),
            inliers: line.inliers,
            rms_px: line.rms_px,
            span: a[0].is_finite().then_some(((a[0], a[1]), (b[0], b[1]))),
            normal: (nx, ny),
            direction: (dx, dy),
        }
    }
}

#[pymethods]
impl PyLine {
    #[new]
    fn new(rho: f64, alpha: f64) -> Result<Self> {
        Ok(PyLine::from(Line::new(rho, alpha)?))
    }
    /// Signed orthogonal distance of `(x, y)` in px, positive on the side away from the origin.
    fn distance(&self, x: f64, y: f64) -> f64 {
        self.line.distance(x, y)
    }
    /// The intersection `(x, y)` with `other`, or None when parallel.
    fn intersection(&self, other: &PyLine) -> Option<(f64, f64)> {
        self.line.intersection(&other.line).map(|[x, y]| (x, y))
    }
    fn __repr__(&self) -> String {
        format!(
            "Line(rho={:.6}, alpha={:.9}, std=({:.2e}, {:.2e}), inliers={})",
            self.rho, self.alpha, self.std.0, self.std.1, self.inliers
        )
    }
}

/// Total-least-squares line through `points` (n x 2, columns x, y); `robust`: Tukey IRLS with
/// MAD-scaled weights.
#[pyfunction]
#[pyo3(signature = (points, *, robust = false))]
fn fit_line_points(py: Python<'_>, points: &Bound<'_, PyAny>, robust: bool) -> Result<PyLine> {
    let pts = points_xy("points", points)?;
    Ok(PyLine::from(py.detach(|| core_fit_line(&pts, robust))?))
}

/// The side view: two silhouette lines and two end-edge centres (see `fit_side_view`). The
/// core's result stays alongside its Python fields (not `get_all`, which would expose it too):
/// tracking from `previous` reads it.
#[pyclass(frozen, name = "SideView", module = "microvis_rs")]
#[derive(Clone)]
pub struct PySideView {
    side: SideView,
    /// The two silhouette lines, nearer the image origin first.
    #[pyo3(get)]
    lines: (PyLine, PyLine),
    /// The two end-edge centres as a 2 x 2 array of rows (x, y), first along the axis first.
    #[pyo3(get)]
    edges: NdArray<[[f64; 2]; 2]>,
    /// Standard deviations of `edges` (same layout).
    #[pyo3(get)]
    edges_std: NdArray<[[f64; 2]; 2]>,
    /// Semi-axis along the cylinder axis of the end faces' thin ellipses, px (0: flat ends).
    #[pyo3(get)]
    bulge: f64,
    /// Numbers of edge points used for the two end edges.
    #[pyo3(get)]
    edge_points: (usize, usize),
    #[pyo3(get)]
    x0: f64,
    #[pyo3(get)]
    y0: f64,
    /// `(std_x0, std_y0)`.
    #[pyo3(get)]
    std_center: (f64, f64),
    /// `[rho1, alpha1, rho2, alpha2, x0, y0]`, the side-view part of the feature vector.
    #[pyo3(get)]
    s: NdArray<[f64; 6]>,
    /// Standard deviations of `s`.
    #[pyo3(get)]
    std: NdArray<[f64; 6]>,
    /// `"dark"` (part darker than the background) or `"bright"`.
    #[pyo3(get)]
    polarity: &'static str,
    /// Optical blur sigma of the edges, px (estimated unless given).
    #[pyo3(get)]
    blur: f64,
    /// Grey-level step between part and background.
    #[pyo3(get)]
    contrast: f64,
    /// True when tracked from `previous`, False after a full-frame detection.
    #[pyo3(get)]
    tracked: bool,
}

impl From<SideView> for PySideView {
    fn from(side: SideView) -> Self {
        let [l0, l1] = side.lines;
        let [e0, e1] = side.edges;
        PySideView {
            side,
            lines: (PyLine::from(l0), PyLine::from(l1)),
            edges: NdArray([[e0.x, e0.y], [e1.x, e1.y]]),
            edges_std: NdArray([[e0.std_x, e0.std_y], [e1.std_x, e1.std_y]]),
            bulge: side.bulge,
            edge_points: (e0.points, e1.points),
            x0: side.x0,
            y0: side.y0,
            std_center: (side.std_x0, side.std_y0),
            // docs/conventions.md order.
            s: NdArray([l0.rho, l0.alpha, l1.rho, l1.alpha, side.x0, side.y0]),
            std: NdArray([
                l0.std_rho,
                l0.std_alpha,
                l1.std_rho,
                l1.std_alpha,
                side.std_x0,
                side.std_y0,
            ]),
            polarity: polarity_name(side.polarity),
            blur: side.blur,
            contrast: side.contrast,
            tracked: side.tracked,
        }
    }
}

#[pymethods]
impl PySideView {
    fn __repr__(&self) -> String {
        let (l0, l1) = (&self.lines.0, &self.lines.1);
        format!(
            "SideView(lines=[(rho={:.4}, alpha={:.6}), (rho={:.4}, alpha={:.6})], x0={:.4}, \
             y0={:.4}, tracked={})",
            l0.rho,
            l0.alpha,
            l1.rho,
            l1.alpha,
            self.x0,
            self.y0,
            if self.tracked { "True" } else { "False" }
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
    let previous = previous.map(|p| p.side);
    let side = detached(
        py,
        &image,
        |view| on_pixels!(view, v => core_fit_side_view(v, roi, &options, previous.as_ref())),
    )?;
    Ok(PySideView::from(side))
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
