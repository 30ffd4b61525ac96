//! Binding of the hexapod's motion law: `MotionModel` plans and evaluates `MotionProfile`s (the
//! emulator's motion and the continuous servo's latency compensation run this one law).

use microvis_core::motion::{AXES, MotionModel, MotionParams, Profile};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::convert::{Real, vector_f64};
use crate::errors::Result;

fn pose_arg(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<[f64; AXES]> {
    let values = vector_f64(what, obj)?;
    values.as_slice().try_into().map_err(|_| {
        PyValueError::new_err(format!(
            "{what}: expected {AXES} values, got {}",
            values.len()
        ))
    })
}

fn time(what: &str, t: f64) -> PyResult<f64> {
    if t.is_finite() {
        Ok(t)
    } else {
        Err(PyValueError::new_err(format!(
            "{what}: expected a finite time, got {t}"
        )))
    }
}

fn speed(velocity: f64) -> PyResult<f64> {
    if velocity.is_finite() && velocity > 0.0 {
        Ok(velocity)
    } else {
        Err(PyValueError::new_err(format!(
            "velocity: expected a finite system velocity > 0 (mm/s), got {velocity}"
        )))
    }
}

/// One planned motion (immutable); times in the planner's seconds.
#[pyclass(name = "MotionProfile", module = "microvis_rs", frozen)]
pub struct PyMotionProfile {
    inner: Profile,
}

#[pymethods]
impl PyMotionProfile {
    #[getter]
    fn start(&self) -> f64 {
        self.inner.start
    }
    /// When the reference comes to rest (``#5`` turns false).
    #[getter]
    fn profile_end(&self) -> f64 {
        self.inner.profile_end
    }
    /// Where the reference comes to rest.
    #[getter]
    fn end(&self) -> Vec<f64> {
        self.inner.end.to_vec()
    }
    #[getter]
    fn moving_axes(&self) -> Vec<bool> {
        self.inner.moving_axes.to_vec()
    }
    /// From then on the encoder is at ``end`` (the servo's ringing below 1e-12 mm).
    #[getter]
    fn rest_at(&self) -> f64 {
        self.inner.rest_at
    }
    fn moving(&self, now: f64) -> bool {
        self.inner.moving(now)
    }
}

/// The motion law of one hexapod: jerk-limited straight moves in pose space (``acceleration_mm_s2``,
/// ``jerk_mm_s3`` along the path, a rotation counting ``1 / rotation_deg_per_mm`` deg per mm)
/// through a second-order position servo (step ``servo_overshoot`` fraction, 2 %
/// ``servo_settling_time_s``). Poses are 6 values X..W (mm, deg).
#[pyclass(name = "MotionModel", module = "microvis_rs", frozen)]
pub struct PyMotionModel {
    inner: MotionModel,
}

impl PyMotionModel {
    pub fn model(&self) -> &MotionModel {
        &self.inner
    }
}

#[pymethods]
impl PyMotionModel {
    #[new]
    #[pyo3(signature = (*, acceleration_mm_s2, jerk_mm_s3, servo_overshoot, servo_settling_time_s, rotation_deg_per_mm))]
    fn new(
        acceleration_mm_s2: Real,
        jerk_mm_s3: Real,
        servo_overshoot: Real,
        servo_settling_time_s: Real,
        rotation_deg_per_mm: Real,
    ) -> Result<Self> {
        let r = rotation_deg_per_mm.0;
        if !(r.is_finite() && r > 0.0) {
            return Err(PyValueError::new_err(format!(
                "rotation_deg_per_mm: expected a finite value > 0, got {r}"
            ))
            .into());
        }
        let inner = MotionModel::new(MotionParams {
            acceleration_mm_s2: acceleration_mm_s2.0,
            jerk_mm_s3: jerk_mm_s3.0,
            servo_overshoot: servo_overshoot.0,
            servo_settling_time_s: servo_settling_time_s.0,
            path_scale: [1.0, 1.0, 1.0, 1.0 / r, 1.0 / r, 1.0 / r],
        })?;
        Ok(PyMotionModel { inner })
    }

    /// ``integral |h| dt`` of the servo: the most it amplifies a velocity, acceleration or jerk.
    #[getter]
    fn servo_gain(&self) -> f64 {
        self.inner.servo_gain()
    }
    /// Rotation deg per path mm (the rotation axes' scale).
    #[getter]
    fn rotation_deg_per_mm(&self) -> f64 {
        1.0 / self.inner.params().path_scale[3]
    }
    #[getter]
    fn zeta(&self) -> f64 {
        self.inner.zeta()
    }
    #[getter]
    fn natural_frequency(&self) -> f64 {
        self.inner.natural_frequency()
    }

    /// The reference's path limits (velocity, acceleration, jerk) at system velocity ``velocity``.
    fn limits(&self, velocity: f64) -> PyResult<(f64, f64, f64)> {
        let l = self.inner.limits(speed(velocity)?);
        Ok((l.velocity, l.acceleration, l.jerk))
    }

    /// The move's length along its path (mm).
    fn path_length(&self, start: &Bound<'_, PyAny>, end: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self
            .inner
            .path_length(&pose_arg("start", start)?, &pose_arg("end", end)?))
    }

    /// Seconds of profile for a move from rest at ``start`` to ``end`` at system velocity ``velocity``.
    fn move_duration(
        &self,
        start: &Bound<'_, PyAny>,
        end: &Bound<'_, PyAny>,
        velocity: f64,
    ) -> PyResult<f64> {
        let distance = self
            .inner
            .path_length(&pose_arg("start", start)?, &pose_arg("end", end)?);
        Ok(self.inner.move_duration(distance, speed(velocity)?))
    }

    fn at_rest(&self, pose: &Bound<'_, PyAny>, now: f64) -> PyResult<PyMotionProfile> {
        let p = pose_arg("pose", pose)?;
        Ok(PyMotionProfile {
            inner: self.inner.at_rest(&p, time("now", now)?),
        })
    }

    /// Go to ``end`` from the state of ``current`` at ``now``.
    fn retarget(
        &self,
        current: &PyMotionProfile,
        now: f64,
        end: &Bound<'_, PyAny>,
        velocity: f64,
    ) -> PyResult<PyMotionProfile> {
        let end = pose_arg("end", end)?;
        Ok(PyMotionProfile {
            inner: self
                .inner
                .retarget(&current.inner, time("now", now)?, &end, speed(velocity)?),
        })
    }

    /// Stop as soon as the limits at ``velocity`` allow, along the current line.
    fn brake(
        &self,
        current: &PyMotionProfile,
        now: f64,
        velocity: f64,
    ) -> PyResult<PyMotionProfile> {
        Ok(PyMotionProfile {
            inner: self
                .inner
                .brake(&current.inner, time("now", now)?, speed(velocity)?),
        })
    }

    /// The encoder pose of ``profile`` at ``now``.
    fn encoder(&self, profile: &PyMotionProfile, now: f64) -> PyResult<Vec<f64>> {
        Ok(self
            .inner
            .encoder(&profile.inner, time("now", now)?)
            .to_vec())
    }

    /// Per axis, when the encoder enters ``tolerance`` of the end for good (on-target window).
    fn settled_after(
        &self,
        profile: &PyMotionProfile,
        tolerance: &Bound<'_, PyAny>,
    ) -> PyResult<Vec<f64>> {
        let tol = pose_arg("tolerance", tolerance)?;
        if tol.iter().any(|t| *t <= 0.0) {
            return Err(PyValueError::new_err(format!(
                "tolerance: every value must be > 0, got {tol:?}"
            )));
        }
        Ok(self.inner.settled_after(&profile.inner, &tol).to_vec())
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyMotionModel>()?;
    m.add_class::<PyMotionProfile>()
}
