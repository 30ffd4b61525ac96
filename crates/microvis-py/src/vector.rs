//! Bindings of the 16-feature vector of eq. 11: `Features`, `measure_features` and
//! `FeatureTracker` (the control loop's path), which share one set of options.

use crate::convert::{FeatureArgs, ImageArg, NdArray};
use crate::errors::{Result, lock};
use crate::features::PyEllipse;
use crate::side_view::PySideView;
use microvis_core::CoreResult;
use microvis_core::features::vector::{
    AnyImage, FEATURE_NAMES, FeatureTracker, Features, measure_features as core_measure_features,
};
use pyo3::exceptions::PyKeyError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Mutex;

/// The 16 features of eq. 11 from the three views, with their standard deviations and parts.
/// The core's result stays alongside its Python fields (not `get_all`, which would expose it
/// too): tracking from `previous` reads it.
#[pyclass(frozen, name = "Features", module = "microvis_rs")]
#[derive(Clone)]
pub struct PyFeatures {
    features: Features,
    /// `[x1, y1, a1, b1, theta1, x2, y2, a2, b2, theta2, rho1, alpha1, rho2, alpha2, x0, y0]`.
    #[pyo3(get)]
    s: NdArray<[f64; 16]>,
    /// Standard deviations of `s` from the image noise (the scatter over repeated frames).
    #[pyo3(get)]
    std: NdArray<[f64; 16]>,
    /// Bounds on the systematic error of `s` from a gap in an end-face rim (occlusion) or uneven
    /// face reflectance seen through defocus (the centres); zeros for a whole, sharp, evenly lit
    /// rim and for the side view. Total uncertainty: `hypot(std, bias_bound)`.
    #[pyo3(get)]
    bias_bound: NdArray<[f64; 16]>,
    /// The names of the entries of `s` (`FEATURE_NAMES`).
    #[pyo3(get)]
    names: &'static [&'static str],
    /// The end-face ellipse of microscope 1.
    #[pyo3(get)]
    ellipse1: PyEllipse,
    /// The end-face ellipse of microscope 3.
    #[pyo3(get)]
    ellipse2: PyEllipse,
    /// Microscope 2's side view (both lines and both end-edge centres).
    #[pyo3(get)]
    side: PySideView,
    /// Per view (1, 2, 3): True when searched over the whole frame instead of tracked.
    #[pyo3(get)]
    reacquired: (bool, bool, bool),
}

impl From<Features> for PyFeatures {
    fn from(features: Features) -> Self {
        let [r1, r2, r3] = features.reacquired;
        PyFeatures {
            features,
            s: NdArray(features.vector()),
            std: NdArray(features.std()),
            bias_bound: NdArray(features.bias_bound()),
            names: &FEATURE_NAMES,
            ellipse1: PyEllipse::from(features.ellipses[0].fit),
            ellipse2: PyEllipse::from(features.ellipses[1].fit),
            side: PySideView::from(features.side),
            reacquired: (r1, r2, r3),
        }
    }
}

#[pymethods]
impl PyFeatures {
    /// The feature called `name` (one of `FEATURE_NAMES`).
    fn __getitem__(&self, name: &str) -> PyResult<f64> {
        FEATURE_NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| self.s.0[i])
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
        let body: Vec<String> = FEATURE_NAMES
            .iter()
            .zip(self.s.0)
            .map(|(n, v)| format!("{n}={v:.4}"))
            .collect();
        format!("Features({})", body.join(", "))
    }
}

/// Runs `f` on the three images' views with the GIL released.
fn detached3<R: Send>(
    py: Python<'_>,
    images: [&Bound<'_, PyAny>; 3],
    f: impl FnOnce([&AnyImage<'_>; 3]) -> Result<R> + Send,
) -> Result<R> {
    let args = [
        ImageArg::extract("img1", images[0])?,
        ImageArg::extract("img2", images[1])?,
        ImageArg::extract("img3", images[2])?,
    ];
    let pixels = args.each_ref().map(|a| a.pixels());
    let views = pixels
        .iter()
        .map(|p| p.view())
        .collect::<CoreResult<Vec<_>>>()?;
    py.detach(|| f([&views[0], &views[1], &views[2]]))
}

/// The 16-element feature vector from microscopes 1, 2, 3 (`img1`, `img2`, `img3`); with
/// `previous`, each view is tracked from it (full-frame search on loss).
#[pyfunction]
#[pyo3(
    signature = (img1, img2, img3, *, previous = None, **options),
    text_signature = "(img1, img2, img3, *, previous=None, roi1=None, roi2=None, roi3=None, \
        polarity1=None, polarity2=None, polarity3=None, blur_sigma=None, range_px=4.0, \
        parallel=True)"
)]
fn measure_features(
    py: Python<'_>,
    img1: &Bound<'_, PyAny>,
    img2: &Bound<'_, PyAny>,
    img3: &Bound<'_, PyAny>,
    previous: Option<PyRef<'_, PyFeatures>>,
    options: Option<&Bound<'_, PyDict>>,
) -> Result<PyFeatures> {
    let options = FeatureArgs::parse("measure_features", options)?;
    let previous = previous.map(|p| p.features);
    let features = detached3(py, [img1, img2, img3], |views| {
        Ok(core_measure_features(views, &options, previous.as_ref())?)
    })?;
    Ok(PyFeatures::from(features))
}

/// Tracks the three views from one `update(img1, img2, img3)` to the next (the control loop's
/// path): narrow bands around the last result, full-frame search at the start, after `reset()`
/// and on loss.
#[pyclass(frozen, name = "FeatureTracker", module = "microvis_rs")]
pub struct PyFeatureTracker {
    inner: Mutex<(FeatureTracker, Option<Features>)>,
}

const TRACKER: &str = "FeatureTracker";

#[pymethods]
impl PyFeatureTracker {
    #[new]
    #[pyo3(
        signature = (**options),
        text_signature = "(*, roi1=None, roi2=None, roi3=None, polarity1=None, polarity2=None, \
            polarity3=None, blur_sigma=None, range_px=4.0, parallel=True)"
    )]
    fn new(options: Option<&Bound<'_, PyDict>>) -> Result<Self> {
        let options = FeatureArgs::parse("FeatureTracker", options)?;
        let tracker = FeatureTracker::new(&options)?;
        Ok(Self {
            inner: Mutex::new((tracker, None)),
        })
    }

    /// The features of the three images, tracked from the last ones.
    fn update(
        &self,
        py: Python<'_>,
        img1: &Bound<'_, PyAny>,
        img2: &Bound<'_, PyAny>,
        img3: &Bound<'_, PyAny>,
    ) -> Result<PyFeatures> {
        let features = detached3(py, [img1, img2, img3], |views| {
            let mut guard = lock(TRACKER, &self.inner)?;
            let features = guard.0.update(views)?;
            guard.1 = Some(features);
            Ok(features)
        })?;
        Ok(PyFeatures::from(features))
    }

    /// Forgets the targets: the next update searches the whole frames.
    fn reset(&self) -> Result<()> {
        let mut g = lock(TRACKER, &self.inner)?;
        g.0.reset();
        g.1 = None;
        Ok(())
    }

    /// The last features measured, or None.
    #[getter]
    fn last(&self) -> Result<Option<PyFeatures>> {
        Ok(lock(TRACKER, &self.inner)?.1.map(PyFeatures::from))
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyFeatures>()?;
    m.add_class::<PyFeatureTracker>()?;
    m.add_function(wrap_pyfunction!(measure_features, m)?)?;
    m.add("FEATURE_NAMES", FEATURE_NAMES.to_vec())?;
    Ok(())
}
