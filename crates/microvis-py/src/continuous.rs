//! Binding of the continuous servo engine: `ContinuousServo`. Every blocking call (start, push,
//! recv, stop, halt) releases the GIL; the tick itself never touches Python.

use std::ffi::CString;
use std::time::{Duration, Instant};

use microvis_core::control::continuous::{
    Compensation, ContinuousConfig, ContinuousServo, Decision, FEATURES, Next,
};
use microvis_core::control::ticker::MAX_SLICE_NS;
use microvis_core::control::{AdaptiveGain, MAX_DOF};
use pyo3::exceptions::{PyRuntimeWarning, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::control::{DEFAULT_SPIN_S, loop_args, stats_dict};
use crate::convert::{FeatureArgs, ImageArg, Real, matrix_f64, vector_f64};
use crate::errors::Result;
use crate::motion::PyMotionModel;

fn seconds_to_ns(what: &str, seconds: f64) -> PyResult<i64> {
    if !seconds.is_finite() || seconds.abs() > 9.0e9 {
        return Err(PyValueError::new_err(format!(
            "{what}: expected a finite time in seconds, got {seconds}"
        )));
    }
    Ok((seconds * 1e9).round() as i64)
}

fn decision_dict<'py>(py: Python<'py>, d: &Decision) -> PyResult<Bound<'py, PyDict>> {
    let s = |ns: i64| ns as f64 * 1e-9;
    let n = d.dof;
    let out = PyDict::new(py);
    out.set_item("index", d.tick.index)?;
    out.set_item("status", d.status.name())?;
    out.set_item("deadline_s", s(d.tick.deadline_ns))?;
    out.set_item("wake_lateness_s", s(d.tick.lateness_ns))?;
    out.set_item("missed", d.tick.missed)?;
    out.set_item("decided_s", s(d.decided_ns))?;
    out.set_item("lateness_s", s(d.lateness_ns))?;
    out.set_item("overrun", d.overrun)?;
    out.set_item("frame_seq", d.frame_seq)?;
    out.set_item("acquired", d.acquired)?;
    out.set_item("exposure_s", (d.frame_seq > 0).then(|| s(d.exposure_ns)))?;
    out.set_item("frame_wait_s", s(d.frame_wait_ns))?;
    out.set_item("features_s", s(d.features_ns))?;
    out.set_item("control_s", s(d.control_ns))?;
    out.set_item("skipped_frames", d.skipped_frames)?;
    out.set_item("late_frames", d.late_frames)?;
    out.set_item("features", d.features.to_vec())?;
    out.set_item(
        "edges",
        [[d.edges[0], d.edges[1]], [d.edges[2], d.edges[3]]],
    )?;
    out.set_item("exposure_pose", d.exposure_pose[..n].to_vec())?;
    out.set_item("error", d.error[..n].to_vec())?;
    out.set_item("compensated", d.compensated[..n].to_vec())?;
    out.set_item("du", d.du[..n].to_vec())?;
    out.set_item("target", d.target[..n].to_vec())?;
    out.set_item("gain", d.gain)?;
    Ok(out)
}

/// The continuous visual servo loop on its own Rust thread (see `microvis_rs.servo.continuous`).
///
/// ``control``: ``dof x 16`` matrix ``G`` with ``e = G (s* - s)`` (mm, deg); ``goal``: ``s*``;
/// ``kp``, ``ki``: PI gains for the period; ``limit``: per-tick bound of each DOF's target change,
/// met by scaling the whole step (its direction kept), times the periods since the last command
/// (at most 2); the first triple's decision (``acquired``, a full-frame search) is a command too;
/// ``start_target``: the hexapod's commanded pose for the DOFs. ``motion`` (a ``MotionModel``)
/// switches the latency compensation on: the motion commanded since each exposure, planned by
/// that law at system velocity ``velocity_mm_s`` from ``command_delay_s`` after each command
/// left, is subtracted from the error; ``axes`` names each DOF's pose axis (0..5, X..W).
/// ``adaptive_gain`` ``(gain_at_zero, gain_at_infinity, slope_at_zero)`` multiplies each PI step
/// by ViSP's ``vpAdaptiveGain`` law of the compensated error's infinity norm (mm, deg).
/// ``hold_band`` (``dof`` values, mm/deg): a compensated error within it on every DOF holds the
/// target (status ``"hold"``, nothing to send). ``watchdog_periods``: periods without a new frame before the loop
/// halts itself. ``priority`` requests SCHED_FIFO (1..99) for the loop thread (a RuntimeWarning if
/// refused). The feature keywords are those of ``FeatureTracker``.
#[pyclass(name = "ContinuousServo", module = "microvis_rs", frozen)]
pub struct PyContinuousServo {
    inner: ContinuousServo,
}

#[pymethods]
impl PyContinuousServo {
    #[new]
    #[pyo3(
        signature = (
        control, goal, kp, ki, limit, start_target, *, period_s, spin_s = DEFAULT_SPIN_S,
        priority = None, motion = None, axes = None, velocity_mm_s = None, command_delay_s = 0.0,
        adaptive_gain = None, hold_band = None, watchdog_periods = 3, capacity = 1024, **options
    ),
    text_signature = "(control, goal, kp, ki, limit, start_target, *, period_s, spin_s=..., \
        priority=None, motion=None, axes=None, velocity_mm_s=None, command_delay_s=0.0, \
        adaptive_gain=None, hold_band=None, watchdog_periods=3, capacity=1024, \
        roi1=None, roi2=None, roi3=None, polarity1=None, polarity2=None, polarity3=None, \
        blur_sigma=None, range_px=4.0)")]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        control: &Bound<'_, PyAny>,
        goal: &Bound<'_, PyAny>,
        kp: &Bound<'_, PyAny>,
        ki: &Bound<'_, PyAny>,
        limit: &Bound<'_, PyAny>,
        start_target: &Bound<'_, PyAny>,
        period_s: f64,
        spin_s: f64,
        priority: Option<i32>,
        motion: Option<PyRef<'_, PyMotionModel>>,
        axes: Option<Vec<usize>>,
        velocity_mm_s: Option<f64>,
        command_delay_s: f64,
        adaptive_gain: Option<(Real, Real, Real)>,
        hold_band: Option<&Bound<'_, PyAny>>,
        watchdog_periods: u32,
        capacity: usize,
        options: Option<&Bound<'_, PyDict>>,
    ) -> Result<Self> {
        let (period_ns, _, spin_ns, _) = loop_args(Real(period_s), "skip", Real(spin_s), None)?;
        let mut features = FeatureArgs::parse("ContinuousServo", options)?;
        if options.is_some_and(|o| o.contains("parallel").unwrap_or(false)) {
            return Err(PyValueError::new_err(
                "ContinuousServo() got an unexpected keyword argument 'parallel' (the loop's \
                 views are measured serially on its own thread)",
            )
            .into());
        }
        features.parallel = false;
        let g = matrix_f64("control", control)?;
        if g.ncols() != FEATURES || g.nrows() == 0 || g.nrows() > MAX_DOF {
            return Err(PyValueError::new_err(format!(
                "control: expected a (dof, 16) matrix with 1 to {MAX_DOF} rows, got ({}, {})",
                g.nrows(),
                g.ncols()
            ))
            .into());
        }
        let dof = g.nrows();
        let control: Vec<f64> = (0..dof)
            .flat_map(|i| (0..FEATURES).map(move |j| (i, j)))
            .map(|(i, j)| g[(i, j)])
            .collect();
        let goal_values = vector_f64("goal", goal)?;
        let goal: [f64; FEATURES] = goal_values.as_slice().try_into().map_err(|_| {
            PyValueError::new_err(format!(
                "goal: expected the 16 features, got {}",
                goal_values.len()
            ))
        })?;
        let compensation = match (motion, axes, velocity_mm_s) {
            (None, None, None) => Compensation::Off,
            (Some(model), Some(axes), Some(velocity)) => Compensation::Profile {
                params: *model.model().params(),
                axes,
                velocity,
                delay_ns: seconds_to_ns("command_delay_s", command_delay_s)?,
            },
            _ => {
                return Err(PyValueError::new_err(
                    "motion, axes and velocity_mm_s: the latency compensation needs all three \
                     (or none: off)",
                )
                .into());
            }
        };
        let config = ContinuousConfig {
            period_ns,
            spin_ns,
            fifo_priority: priority,
            features,
            dof,
            control,
            goal,
            kp: vector_f64("kp", kp)?,
            ki: vector_f64("ki", ki)?,
            limit: vector_f64("limit", limit)?,
            start_target: vector_f64("start_target", start_target)?,
            compensation,
            adaptive_gain: adaptive_gain
                .map(|(zero, infinity, slope)| AdaptiveGain::new(zero.0, infinity.0, slope.0))
                .transpose()?,
            hold_band: hold_band.map(|b| vector_f64("hold_band", b)).transpose()?,
            watchdog_periods,
            capacity,
        };
        let inner = py.detach(|| ContinuousServo::start(config))?;
        if let Some(Err(reason)) = inner.realtime() {
            let message = format!(
                "ContinuousServo: SCHED_FIFO priority {} refused ({reason}); running with normal scheduling",
                priority.unwrap_or_default()
            );
            let message = CString::new(message).expect("message has no NUL");
            PyErr::warn(py, &py.get_type::<PyRuntimeWarning>(), &message, 1)?;
        }
        Ok(PyContinuousServo { inner })
    }

    /// Hands a frame triple (microscopes 1, 2, 3) exposed at ``exposure_s`` (``time.monotonic()``
    /// seconds) to the loop, replacing any triple not yet taken; returns its sequence number.
    fn push(
        &self,
        py: Python<'_>,
        img1: &Bound<'_, PyAny>,
        img2: &Bound<'_, PyAny>,
        img3: &Bound<'_, PyAny>,
        exposure_s: f64,
    ) -> Result<u64> {
        let exposure_ns = seconds_to_ns("exposure_s", exposure_s)?;
        let args = [
            ImageArg::extract("img1", img1)?,
            ImageArg::extract("img2", img2)?,
            ImageArg::extract("img3", img3)?,
        ];
        let pixels = args.each_ref().map(|a| a.pixels());
        let views = [pixels[0].view()?, pixels[1].view()?, pixels[2].view()?];
        let mailbox = self.inner.mailbox();
        Ok(py.detach(|| mailbox.push([&views[0], &views[1], &views[2]], exposure_ns)))
    }

    /// Every decision queued, oldest first: waits up to ``timeout_s`` (None: until one arrives)
    /// for the first, GIL released, Ctrl-C honoured. Empty on timeout or once the loop has ended
    /// and everything was read. Only the newest ``"command"`` is worth sending: targets are
    /// absolute.
    #[pyo3(signature = (timeout_s = None))]
    fn recv<'py>(
        &self,
        py: Python<'py>,
        timeout_s: Option<f64>,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let deadline = match timeout_s {
            None => None,
            Some(t) if t == f64::INFINITY => None,
            Some(t) if t >= 0.0 && t.is_finite() => {
                Some(Instant::now() + Duration::from_secs_f64(t))
            }
            Some(t) => {
                return Err(PyValueError::new_err(format!(
                    "timeout_s: expected a number >= 0 or None, got {t}"
                )));
            }
        };
        let max_slice = Duration::from_nanos(MAX_SLICE_NS as u64);
        let mut out = Vec::new();
        loop {
            let slice = deadline.map_or(max_slice, |d| {
                d.saturating_duration_since(Instant::now()).min(max_slice)
            });
            match py.detach(|| self.inner.recv_timeout(slice)) {
                Next::Decision(d) => {
                    out.push(decision_dict(py, &d)?);
                    break;
                }
                Next::Finished => return Ok(out),
                Next::Empty if deadline.is_some_and(|d| Instant::now() >= d) => return Ok(out),
                Next::Empty => py.check_signals()?,
            }
        }
        while let Next::Decision(d) = self.inner.try_recv() {
            out.push(decision_dict(py, &d)?);
        }
        Ok(out)
    }

    /// Reports that the command of tick ``index`` was sent at ``sent_s`` (``time.monotonic()``
    /// seconds), for the latency compensation's model of the motion.
    fn sent(&self, index: u64, sent_s: f64) -> PyResult<()> {
        self.inner.sent(index, seconds_to_ns("sent_s", sent_s)?);
        Ok(())
    }

    /// Replaces the control matrix ``G`` (``dof x 16``) from the next tick on.
    fn set_control(&self, control: &Bound<'_, PyAny>) -> Result<()> {
        let g = matrix_f64("control", control)?;
        if g.nrows() != self.inner.dof() || g.ncols() != FEATURES {
            return Err(PyValueError::new_err(format!(
                "control: expected shape ({}, 16), got ({}, {})",
                self.inner.dof(),
                g.nrows(),
                g.ncols()
            ))
            .into());
        }
        let values: Vec<f64> = (0..g.nrows())
            .flat_map(|i| (0..FEATURES).map(move |j| (i, j)))
            .map(|(i, j)| g[(i, j)])
            .collect();
        Ok(self.inner.set_control(&values)?)
    }

    /// Ends the loop; queued decisions stay readable.
    fn stop(&self, py: Python<'_>) {
        py.detach(|| self.inner.stop());
    }

    /// Ends the loop and discards every queued decision: nothing more is returned to send.
    fn halt(&self, py: Python<'_>) {
        py.detach(|| self.inner.halt());
    }

    /// The loop clock's wake-up statistics (as ``Ticker.stats``).
    #[getter]
    fn tick_stats<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyDict>> {
        stats_dict(py, &self.inner.tick_stats().snapshot())
    }

    /// Lateness of the published decisions past their deadlines; ``overruns``: decisions
    /// published after the next deadline.
    #[getter]
    fn decision_stats<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyDict>> {
        stats_dict(py, &self.inner.decision_stats().snapshot())
    }

    #[getter]
    fn dof(&self) -> usize {
        self.inner.dof()
    }
    /// Decisions that did not fit in the channel.
    #[getter]
    fn dropped(&self) -> u64 {
        self.inner.dropped()
    }
    #[getter]
    fn pushed(&self) -> u64 {
        self.inner.mailbox().pushed()
    }
    /// Triples replaced before a tick took them.
    #[getter]
    fn skipped(&self) -> u64 {
        self.inner.mailbox().skipped()
    }
    #[getter]
    fn running(&self) -> bool {
        self.inner.is_running()
    }
    #[getter]
    fn halted(&self) -> bool {
        self.inner.halted()
    }
    /// Why the loop halted itself (watchdog, lost features), or None.
    #[getter]
    fn failure(&self) -> Option<String> {
        self.inner.failure()
    }

    fn __repr__(&self) -> String {
        format!(
            "ContinuousServo(dof={}, running={}, halted={}, pushed={})",
            self.inner.dof(),
            self.inner.is_running(),
            self.inner.halted(),
            self.inner.mailbox().pushed()
        )
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyContinuousServo>()
}
