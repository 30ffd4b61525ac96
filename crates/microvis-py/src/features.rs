//! Bindings of the end-face measurements: `Ellipse`, `fit_ellipse`, `fit_ellipse_points`,
//! `EllipseTracker`, `Sphere`, `fit_sphere`, `detect_edges`. Image arguments go through the
//! shared conversion of `convert.rs` (uint8/uint16, strided views read in place).

use crate::convert::{ImageArg, NdArray, Roi, Wrap, detached, on_pixels, points_xy};
use crate::errors::{Result, lock};
use microvis_core::features::edges::{EdgeParams, EdgePoint, detect};
use microvis_core::features::ellipse::{CircleFit, Ellipse, EllipseFit, FitOptions, fit_points};
use microvis_core::features::ellipse_track::{
    EllipseParams, EllipseTracker as CoreTracker, fit_ellipse as core_fit_ellipse,
    fit_sphere as core_fit_sphere,
};
use microvis_core::features::focus::too_defocused;
use microvis_core::features::locate::Polarity;
use microvis_core::image::roi_view;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2};
use pyo3::prelude::*;
use std::sync::Mutex;

/// The five numbers `(xc, yc, a, b, theta)` of an ellipse, or their standard deviations.
type Parameters = (f64, f64, f64, f64, f64);

/// An ellipse `(xc, yc, a, b, theta)`: centre px, semi-axes `a >= b` px, `theta` the major axis
/// from +x towards +y in radians, in `(-pi/2, pi/2]`. `std` holds the standard deviations of
/// the same five numbers from the image noise (zeros for a given ellipse), `bias_bound` the bound
/// on their systematic error from a gap in the rim or, for the centre, uneven face reflectance
/// seen through defocus (zeros for a whole, sharp, evenly lit rim; total uncertainty
/// `hypot(std, bias_bound)`), `inliers` the supporting edge points.
#[pyclass(frozen, get_all, name = "Ellipse", module = "microvis_rs")]
#[derive(Clone)]
pub struct PyEllipse {
    xc: f64,
    yc: f64,
    a: f64,
    b: f64,
    theta: f64,
    /// Standard deviations of `(xc, yc, a, b, theta)` from the image noise.
    std: Parameters,
    /// Bound on the systematic error of `(xc, yc, a, b, theta)` from a gap in the rim or, for the
    /// centre, uneven face reflectance seen through defocus (zeros for a whole, sharp, evenly lit
    /// rim).
    bias_bound: Parameters,
    /// 5x5 covariance of `(xc, yc, a, b, theta)`.
    cov: NdArray<[[f64; 5]; 5]>,
    inliers: usize,
    rms_px: f64,
    /// Optical blur sigma measured on the rim's edge profiles, px (NaN for a given ellipse).
    blur_px: f64,
    /// Whether the view is too defocused to trust (`blur_px > MAX_TRUSTED_BLUR_PX`).
    defocused: bool,
}

impl From<EllipseFit> for PyEllipse {
    fn from(fit: EllipseFit) -> Self {
        let Ellipse {
            xc,
            yc,
            a,
            b,
            theta,
        } = fit.ellipse;
        let [s0, s1, s2, s3, s4] = fit.std;
        let [b0, b1, b2, b3, b4] = fit.bias_bound;
        PyEllipse {
            xc,
            yc,
            a,
            b,
            theta,
            std: (s0, s1, s2, s3, s4),
            bias_bound: (b0, b1, b2, b3, b4),
            cov: NdArray(fit.cov),
            inliers: fit.inliers,
            rms_px: fit.rms_px,
            blur_px: fit.blur_px,
            defocused: too_defocused(fit.blur_px),
        }
    }
}

/// A given ellipse: no uncertainty, no supporting points.
fn given(ellipse: Ellipse) -> PyEllipse {
    PyEllipse::from(EllipseFit {
        ellipse,
        std: [0.0; 5],
        cov: [[0.0; 5]; 5],
        inliers: 0,
        rms_px: 0.0,
        blur_px: f64::NAN,
        bias_bound: [0.0; 5],
    })
}

#[pymethods]
impl PyEllipse {
    #[new]
    fn new(xc: f64, yc: f64, a: f64, b: f64, theta: f64) -> Result<Self> {
        Ok(given(Ellipse::new(xc, yc, a, b, theta)?))
    }

    /// From OpenCV's `fitEllipse` result `((cx, cy), (width, height), angle_deg)`: full axes,
    /// the angle of the `width` side in degrees.
    #[staticmethod]
    fn from_opencv(rect: ((f64, f64), (f64, f64), f64)) -> Result<Self> {
        let ((cx, cy), (w, h), angle) = rect;
        let theta = angle.to_radians() - std::f64::consts::FRAC_PI_2;
        Ok(given(Ellipse::new(cx, cy, 0.5 * h, 0.5 * w, theta)?))
    }

    /// `(xc, yc, a, b, theta)`.
    fn to_tuple(&self) -> Parameters {
        (self.xc, self.yc, self.a, self.b, self.theta)
    }
    /// OpenCV's `RotatedRect` form `((cx, cy), (2 b, 2 a), angle of the minor axis in degrees)`.
    fn to_opencv(&self) -> ((f64, f64), (f64, f64), f64) {
        let angle = (self.theta + std::f64::consts::FRAC_PI_2)
            .to_degrees()
            .rem_euclid(180.0);
        ((self.xc, self.yc), (2.0 * self.b, 2.0 * self.a), angle)
    }
    fn __iter__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.to_tuple()
            .into_pyobject(py)?
            .try_iter()
            .map(|it| it.into_any())
    }
    fn __len__(&self) -> usize {
        5
    }
    fn __eq__(&self, other: &Bound<'_, PyAny>) -> bool {
        other
            .cast::<PyEllipse>()
            .is_ok_and(|o| o.get().to_tuple() == self.to_tuple())
    }
    fn __hash__(&self) -> u64 {
        use std::hash::{Hash, Hasher};
        let (xc, yc, a, b, theta) = self.to_tuple();
        let mut h = std::collections::hash_map::DefaultHasher::new();
        [xc, yc, a, b, theta].map(f64::to_bits).hash(&mut h);
        h.finish()
    }
    fn __repr__(&self) -> String {
        format!(
            "Ellipse(xc={:.4}, yc={:.4}, a={:.4}, b={:.4}, theta={:.5}, inliers={}, rms_px={:.4})",
            self.xc, self.yc, self.a, self.b, self.theta, self.inliers, self.rms_px
        )
    }
}

/// A disc (the calibration sphere): centre and radius in px, `std` of `(xc, yc, radius)`.
#[pyclass(frozen, get_all, name = "Sphere", module = "microvis_rs")]
pub struct PySphere {
    xc: f64,
    yc: f64,
    radius: f64,
    std: (f64, f64, f64),
    inliers: usize,
    rms_px: f64,
}

impl From<CircleFit> for PySphere {
    fn from(fit: CircleFit) -> Self {
        let [sx, sy, sr] = fit.std;
        PySphere {
            xc: fit.xc,
            yc: fit.yc,
            radius: fit.radius,
            std: (sx, sy, sr),
            inliers: fit.inliers,
            rms_px: fit.rms_px,
        }
    }
}

#[pymethods]
impl PySphere {
    /// `(xc, yc, radius)`.
    fn to_tuple(&self) -> (f64, f64, f64) {
        (self.xc, self.yc, self.radius)
    }
    fn __repr__(&self) -> String {
        format!(
            "Sphere(xc={:.4}, yc={:.4}, radius={:.4}, inliers={})",
            self.xc, self.yc, self.radius, self.inliers
        )
    }
}

fn params(
    polarity: Option<Wrap<Polarity>>,
    blur_sigma: Option<f64>,
    site_spacing: f64,
) -> Result<EllipseParams> {
    let p = EllipseParams {
        polarity: Wrap::or_any(polarity),
        blur_sigma,
        site_spacing,
        ..EllipseParams::default()
    };
    p.validate()?;
    Ok(p)
}

/// The dominant ellipse of an end-face image (uint8 or uint16, `roi = (x, y, width, height)`),
/// sub-pixel, bias-corrected, with per-parameter standard deviations.
#[pyfunction]
#[pyo3(signature = (image, roi = None, *, polarity = None, blur_sigma = None, site_spacing = 1.0))]
fn fit_ellipse(
    py: Python<'_>,
    image: &Bound<'_, PyAny>,
    roi: Option<Roi>,
    polarity: Option<Wrap<Polarity>>,
    blur_sigma: Option<f64>,
    site_spacing: f64,
) -> Result<PyEllipse> {
    let image = ImageArg::extract("image", image)?;
    let (roi, p) = (
        Roi::bounds(roi),
        params(polarity, blur_sigma, site_spacing)?,
    );
    let m = detached(
        py,
        &image,
        |view| on_pixels!(view, v => core_fit_ellipse(v, roi, &p)),
    )?;
    Ok(PyEllipse::from(m.fit))
}

/// The ellipse through n x 2 points `(x, y)` (n >= 5; with exactly 5 the std are NaN): Taubin's
/// fit refined by orthogonal distances, with Tukey weights when `robust`.
#[pyfunction]
#[pyo3(signature = (points, *, robust = true))]
fn fit_ellipse_points(
    py: Python<'_>,
    points: &Bound<'_, PyAny>,
    robust: bool,
) -> Result<PyEllipse> {
    let pts = points_xy("points", points)?;
    let options = FitOptions {
        robust,
        ..FitOptions::default()
    };
    Ok(PyEllipse::from(py.detach(|| fit_points(&pts, &options))?))
}

/// Centre and radius of the calibration sphere's disc.
#[pyfunction]
#[pyo3(signature = (image, roi = None, *, polarity = None, blur_sigma = None))]
fn fit_sphere(
    py: Python<'_>,
    image: &Bound<'_, PyAny>,
    roi: Option<Roi>,
    polarity: Option<Wrap<Polarity>>,
    blur_sigma: Option<f64>,
) -> Result<PySphere> {
    let image = ImageArg::extract("image", image)?;
    let (roi, p) = (Roi::bounds(roi), params(polarity, blur_sigma, 1.0)?);
    let fit = detached(
        py,
        &image,
        |view| on_pixels!(view, v => core_fit_sphere(v, roi, &p)),
    )?;
    Ok(PySphere::from(fit))
}

/// Tracking mode: `update(image)` measures in a band of `range_px` around the last ellipse and
/// searches the whole frame (or `roi`) at the start, after `reset()` and when the target is lost.
/// Sites every `site_spacing` px of arc (1.5 by default: neighbouring profiles overlap, so this
/// costs ~3 % of centre precision against 1.0 and saves a fifth of the time), and at most
/// 540-700 sites a view (a large ellipse's are sparser).
#[pyclass(frozen, name = "EllipseTracker", module = "microvis_rs")]
pub struct PyEllipseTracker {
    inner: Mutex<(CoreTracker, bool)>,
}

#[pymethods]
impl PyEllipseTracker {
    #[new]
    #[pyo3(signature = (roi = None, *, polarity = None, blur_sigma = None, range_px = 4.0, site_spacing = 1.5))]
    fn new(
        roi: Option<Roi>,
        polarity: Option<Wrap<Polarity>>,
        blur_sigma: Option<f64>,
        range_px: f64,
        site_spacing: f64,
    ) -> Result<Self> {
        let p = params(polarity, blur_sigma, site_spacing)?;
        let tracker = CoreTracker::new(p, Roi::bounds(roi), Some(range_px))?;
        Ok(Self {
            inner: Mutex::new((tracker, false)),
        })
    }

    /// The ellipse in `image`, tracked from the last one (whole-frame search when lost).
    fn update(&self, py: Python<'_>, image: &Bound<'_, PyAny>) -> Result<PyEllipse> {
        let image = ImageArg::extract("image", image)?;
        let (m, _) = detached(py, &image, |view| {
            let mut guard = lock(TRACKER, &self.inner)?;
            let out = on_pixels!(view, v => guard.0.update(v));
            guard.1 = matches!(out, Ok((_, true)));
            Ok::<_, crate::errors::Error>(out?)
        })?;
        Ok(PyEllipse::from(m.fit))
    }

    /// Forgets the target: the next update searches the whole frame.
    fn reset(&self) -> Result<()> {
        lock(TRACKER, &self.inner)?.0.reset();
        Ok(())
    }

    /// The last ellipse measured, or None.
    #[getter]
    fn ellipse(&self) -> Result<Option<Parameters>> {
        let g = lock(TRACKER, &self.inner)?;
        Ok(g.0.ellipse().map(|e| (e.xc, e.yc, e.a, e.b, e.theta)))
    }

    /// Whether the last update searched the whole frame (start, reset or loss).
    #[getter]
    fn reacquired(&self) -> Result<bool> {
        Ok(lock(TRACKER, &self.inner)?.1)
    }
}

/// Sub-pixel edge points of an image as an (n, 6) float64 array with columns
/// `x, y, nx, ny, magnitude, chain` (unit gradient direction dark -> bright, chain index).
#[pyfunction]
#[pyo3(signature = (image, roi = None, *, sigma = 1.5, low = 5.0, high = 15.0, min_chain = 10))]
fn detect_edges<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    roi: Option<Roi>,
    sigma: f64,
    low: f32,
    high: f32,
    min_chain: usize,
) -> Result<Bound<'py, PyArray2<f64>>> {
    let image = ImageArg::extract("image", image)?;
    let roi = Roi::bounds(roi);
    let p = EdgeParams {
        sigma,
        low,
        high,
        min_chain,
    };
    let pts = detached(py, &image, |view| {
        on_pixels!(view, v => {
            let (view, dx, dy) = roi_view(v, roi)?;
            let mut pts: Vec<EdgePoint> = detect(&view, &p)?;
            for q in &mut pts {
                q.x += dx;
                q.y += dy;
            }
            Ok::<_, microvis_core::CoreError>(pts)
        })
    })?;
    let arr = Array2::from_shape_fn((pts.len(), 6), |(i, j)| {
        let q = &pts[i];
        match j {
            0 => q.x,
            1 => q.y,
            2 => f64::from(q.nx),
            3 => f64::from(q.ny),
            4 => f64::from(q.magnitude),
            _ => f64::from(q.chain),
        }
    });
    Ok(arr.into_pyarray(py))
}

const TRACKER: &str = "EllipseTracker";

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyEllipse>()?;
    m.add_class::<PySphere>()?;
    m.add_class::<PyEllipseTracker>()?;
    m.add_function(wrap_pyfunction!(fit_ellipse, m)?)?;
    m.add_function(wrap_pyfunction!(fit_ellipse_points, m)?)?;
    m.add_function(wrap_pyfunction!(fit_sphere, m)?)?;
    m.add_function(wrap_pyfunction!(detect_edges, m)?)?;
    Ok(())
}
