//! Bindings of the control core: `IncrementalPI`, `Ticker`, `PeriodicThread` and their `Tick`.

use std::ffi::CString;
use std::time::{Duration, Instant};

use microvis_core::control::ticker::{MAX_SLICE_NS, period_ns_from_secs, spin_ns_from_secs};
use microvis_core::control::{
    IncrementalPi, Limit, LoopClock, MAX_DOF, MonotonicClock, Overrun, PeriodicConfig,
    PeriodicThread, Received, StatsSnapshot, Tick,
};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeWarning, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyFloat, PyInt, PyList, PyTuple};

use crate::convert::{Real, in_place_readable, out_vector, vector_f64};
use crate::errors::Result;

/// Spin before each deadline: covers the wake-up latency of clock_nanosleep on a VM, whose tail
/// reaches ~200 us (with a 100 us spin the Ticker's p99 lateness was 105-121 us on a quiet
/// 2-vCPU VM). Costs a fifth of a core at 1 kHz; `spin_s` trades it back.
pub(crate) const DEFAULT_SPIN_S: f64 = 200e-6;
const DEFAULT_CAPACITY: i64 = 4096;

/// Runs `f` on the float64 values of `e`: in place for a contiguous 1-D float64 ndarray, from a
/// stack buffer for a short list or tuple of numbers, else on a converted copy (other dtypes,
/// strided arrays; this path also produces the errors, naming `what`).
fn with_f64_slice<R>(
    what: &str,
    e: &Bound<'_, PyAny>,
    f: impl FnOnce(&[f64]) -> Result<R>,
) -> Result<R> {
    // try_readonly: an array borrowed for writing (`step_into(x, x)`) is read as a copy below.
    if let Ok(array) = e.cast::<PyArray1<f64>>()
        && let Ok(view) = array.try_readonly()
        && in_place_readable(&view)
        && let Ok(slice) = view.as_slice()
    {
        return f(slice);
    }
    let mut buffer = [0.0; MAX_DOF];
    let short = if let Ok(list) = e.cast::<PyList>() {
        fill_from(list.iter(), &mut buffer)
    } else if let Ok(tuple) = e.cast::<PyTuple>() {
        fill_from(tuple.iter(), &mut buffer)
    } else {
        None
    };
    match short {
        Some(n) => f(&buffer[..n]),
        None => f(&vector_f64(what, e)?),
    }
}

/// Numbers of a short sequence into `buffer`; None if it is too long or holds a non-number.
fn fill_from<'py>(
    items: impl ExactSizeIterator<Item = Bound<'py, PyAny>>,
    buffer: &mut [f64; MAX_DOF],
) -> Option<usize> {
    let n = items.len();
    if n > MAX_DOF {
        return None;
    }
    for (slot, item) in buffer.iter_mut().zip(items) {
        *slot = item.extract::<f64>().ok()?;
    }
    Some(n)
}

/// A real number: Python or numpy scalar, or a 0-d array.
fn is_scalar(obj: &Bound<'_, PyAny>) -> PyResult<bool> {
    if obj.is_instance_of::<PyFloat>() || obj.is_instance_of::<PyInt>() {
        return Ok(true);
    }
    if let Ok(array) = obj.cast::<PyUntypedArray>() {
        return Ok(array.ndim() == 0);
    }
    let real = obj.py().import("numbers")?.getattr("Real")?;
    obj.is_instance(&real)
}

/// Incremental PI controller (paper eq. 15): ``du(k) = Kp (e(k) - e(k-1)) + Ki e(k)``.
#[pyclass(name = "IncrementalPI", module = "microvis_rs")]
pub struct PyIncrementalPi {
    inner: IncrementalPi,
}

#[pymethods]
impl PyIncrementalPi {
    #[new]
    #[pyo3(signature = (kp, ki, limit = None))]
    fn new(
        kp: &Bound<'_, PyAny>,
        ki: &Bound<'_, PyAny>,
        limit: Option<&Bound<'_, PyAny>>,
    ) -> Result<Self> {
        let kp = vector_f64("kp", kp)?;
        let ki = vector_f64("ki", ki)?;
        let per_axis;
        let limit = match limit {
            None => Limit::None,
            Some(l) if is_scalar(l)? => Limit::Uniform(l.extract::<f64>()?),
            Some(l) => {
                per_axis = vector_f64("limit", l)?;
                Limit::PerAxis(&per_axis)
            }
        };
        let inner = IncrementalPi::new(&kp, &ki, limit)?;
        Ok(PyIncrementalPi { inner })
    }

    /// One step: returns du(k) as a new float64 array and remembers e as e(k-1).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        e: &Bound<'py, PyAny>,
    ) -> Result<Bound<'py, PyArray1<f64>>> {
        let mut du = [0.0; MAX_DOF];
        let du = &mut du[..self.inner.dof()];
        with_f64_slice("e", e, |e| Ok(self.inner.step(e, du)?))?;
        Ok(PyArray1::from_slice(py, du))
    }

    /// One step writing du(k) into ``out`` (a contiguous float64 array of the controller's length).
    fn step_into(&mut self, e: &Bound<'_, PyAny>, out: &Bound<'_, PyAny>) -> Result<()> {
        let out = out_vector(out, self.inner.dof())?;
        let mut out = out
            .try_readwrite()
            .map_err(|err| PyValueError::new_err(format!("out: cannot be written ({err})")))?;
        let out = out
            .as_slice_mut()
            .map_err(|_| PyValueError::new_err("out: expected a contiguous float64 array"))?;
        with_f64_slice("e", e, |e| Ok(self.inner.step(e, out)?))
    }

    /// Back to e(-1) = 0.
    fn reset(&mut self) {
        self.inner.reset();
    }

    #[getter]
    fn kp<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.kp())
    }
    #[getter]
    fn ki<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.ki())
    }
    #[getter]
    fn limit<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.inner.limit().map(|l| PyArray1::from_slice(py, l))
    }
    #[getter]
    fn previous_error<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.previous_error())
    }
    #[getter]
    fn steps(&self) -> u64 {
        self.inner.steps()
    }
    #[getter]
    fn dof(&self) -> usize {
        self.inner.dof()
    }
    fn __len__(&self) -> usize {
        self.inner.dof()
    }
    fn __repr__(&self) -> String {
        format!(
            "IncrementalPI(kp={:?}, ki={:?}, limit={:?}, steps={})",
            self.inner.kp(),
            self.inner.ki(),
            self.inner.limit(),
            self.inner.steps()
        )
    }
}

/// One tick of a loop; times are CLOCK_MONOTONIC seconds (the clock of ``time.monotonic()``).
#[pyclass(name = "Tick", module = "microvis_rs", frozen, get_all)]
pub struct PyTick {
    /// Grid index k of the deadline ``start + k * period`` (skipped deadlines leave gaps).
    index: u64,
    deadline_s: f64,
    wake_s: f64,
    lateness_s: f64,
    /// Deadlines missed just before this tick (skipped, or this one when it came late).
    missed: u64,
}

impl From<&Tick> for PyTick {
    fn from(t: &Tick) -> Self {
        PyTick {
            index: t.index,
            deadline_s: t.deadline_ns as f64 * 1e-9,
            wake_s: t.wake_ns as f64 * 1e-9,
            lateness_s: t.lateness_ns as f64 * 1e-9,
            missed: t.missed,
        }
    }
}

#[pymethods]
impl PyTick {
    fn __repr__(&self) -> String {
        format!(
            "Tick(index={}, deadline_s={:.9}, lateness_s={:.3e}, missed={})",
            self.index, self.deadline_s, self.lateness_s, self.missed
        )
    }
}

pub(crate) fn stats_dict<'py>(py: Python<'py>, s: &StatsSnapshot) -> Result<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("ticks", s.ticks)?;
    d.set_item("overruns", s.overruns)?;
    d.set_item("period_s", s.period_s)?;
    d.set_item("mean_s", s.mean_s)?;
    d.set_item("p50_s", s.p50_s)?;
    d.set_item("p90_s", s.p90_s)?;
    d.set_item("p99_s", s.p99_s)?;
    d.set_item("p999_s", s.p999_s)?;
    d.set_item("max_s", s.max_s)?;
    d.set_item("elapsed_s", s.elapsed_s)?;
    d.set_item("drift_s", s.drift_s)?;
    Ok(d)
}

/// Common constructor arguments of both loop kinds, checked and named.
pub(crate) fn loop_args(
    Real(period_s): Real,
    overrun: &str,
    Real(spin_s): Real,
    count: Option<i64>,
) -> Result<(i64, Overrun, i64, Option<u64>)> {
    let period_ns = period_ns_from_secs("period_s", period_s)?;
    let policy = Overrun::parse("overrun", overrun)?;
    let spin_ns = spin_ns_from_secs("spin_s", spin_s)?;
    let count = match count {
        None => None,
        Some(n) if n >= 1 => Some(n as u64),
        Some(n) => {
            return Err(PyValueError::new_err(format!(
                "count: expected a positive number of ticks or None, got {n}"
            ))
            .into());
        }
    };
    Ok((period_ns, policy, spin_ns, count))
}

/// Fixed-rate clock: iterating waits for the next absolute deadline and yields its grid index.
/// Waits release the GIL and check for Ctrl-C every <= 50 ms; the waiting thread's timer slack
/// and scheduler slice are tuned on its first wait (lasting per-thread settings, see
/// `Clock::prepare_thread`).
#[pyclass(name = "Ticker", module = "microvis_rs")]
pub struct PyTicker {
    clock: LoopClock<MonotonicClock>,
    last: Option<Tick>,
    closed: bool,
}

impl PyTicker {
    fn next_tick(&mut self, py: Python<'_>) -> Result<Option<Tick>> {
        if self.closed || self.clock.finished() {
            return Ok(None);
        }
        let plan = self.clock.begin();
        let clock = &self.clock;
        while !py.detach(|| clock.wait_slice(&plan, MAX_SLICE_NS)) {
            py.check_signals()?;
        }
        let tick = self.clock.finish(plan);
        self.last = Some(tick);
        Ok(Some(tick))
    }
}

#[pymethods]
impl PyTicker {
    #[new]
    #[pyo3(signature = (period_s, *, overrun = "skip", spin_s = Real(DEFAULT_SPIN_S), count = None))]
    fn new(period_s: Real, overrun: &str, spin_s: Real, count: Option<i64>) -> Result<Self> {
        let (period_ns, policy, spin_ns, count) = loop_args(period_s, overrun, spin_s, count)?;
        Ok(PyTicker {
            clock: LoopClock::new(MonotonicClock, period_ns, policy, spin_ns, count),
            last: None,
            closed: false,
        })
    }

    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    /// Waits for the next deadline (GIL released) and returns its grid index.
    fn __next__(&mut self, py: Python<'_>) -> Result<Option<u64>> {
        Ok(self.next_tick(py)?.map(|t| t.index))
    }

    /// Like ``next(ticker)`` but returns the full Tick (None once finished or closed).
    fn wait(&mut self, py: Python<'_>) -> Result<Option<PyTick>> {
        Ok(self.next_tick(py)?.as_ref().map(PyTick::from))
    }

    /// Lateness statistics since the start (or the last reset).
    fn stats<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyDict>> {
        stats_dict(py, &self.clock.stats().snapshot())
    }

    /// Restarts the grid at the next wait, clears the statistics and reopens a closed ticker.
    fn reset(&mut self) {
        self.clock.reset();
        self.last = None;
        self.closed = false;
    }

    /// Ends iteration: further waits return at once (StopIteration).
    fn close(&mut self) {
        self.closed = true;
    }

    fn __enter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    #[pyo3(signature = (*_exc))]
    fn __exit__(&mut self, _exc: &Bound<'_, PyTuple>) {
        self.close();
    }

    /// The latest tick, or None before the first.
    #[getter]
    fn last(&self) -> Option<PyTick> {
        self.last.as_ref().map(PyTick::from)
    }
    #[getter]
    fn period_s(&self) -> f64 {
        self.clock.schedule().period_ns() as f64 * 1e-9
    }
    #[getter]
    fn overrun(&self) -> &'static str {
        self.clock.schedule().policy().name()
    }
    #[getter]
    fn spin_s(&self) -> f64 {
        self.clock.spin_ns() as f64 * 1e-9
    }
    #[getter]
    fn count(&self) -> Option<u64> {
        self.clock.count()
    }
    #[getter]
    fn closed(&self) -> bool {
        self.closed
    }
    fn __repr__(&self) -> String {
        format!(
            "Ticker(period_s={}, overrun={:?}, ticks={})",
            self.period_s(),
            self.overrun(),
            self.clock.stats().ticks()
        )
    }
}

/// A fixed-rate loop on its own Rust thread that never touches Python; ticks arrive through a
/// bounded channel (dropped and counted when full).
#[pyclass(name = "PeriodicThread", module = "microvis_rs", frozen)]
pub struct PyPeriodicThread {
    inner: PeriodicThread,
}

#[pymethods]
impl PyPeriodicThread {
    #[new]
    #[pyo3(signature = (
        period_s, *, overrun = "skip", spin_s = Real(DEFAULT_SPIN_S), count = None,
        capacity = DEFAULT_CAPACITY, priority = None
    ))]
    fn new(
        py: Python<'_>,
        period_s: Real,
        overrun: &str,
        spin_s: Real,
        count: Option<i64>,
        capacity: i64,
        priority: Option<i64>,
    ) -> Result<Self> {
        let (period_ns, overrun, spin_ns, count) = loop_args(period_s, overrun, spin_s, count)?;
        let capacity = usize::try_from(capacity).map_err(|_| {
            PyValueError::new_err(format!("capacity: expected >= 1, got {capacity}"))
        })?;
        let fifo_priority = priority
            .map(|p| {
                i32::try_from(p).map_err(|_| {
                    PyValueError::new_err(format!("priority: expected 1 to 99, got {p}"))
                })
            })
            .transpose()?;
        let config = PeriodicConfig {
            period_ns,
            overrun,
            spin_ns,
            count,
            capacity,
            fifo_priority,
        };
        let inner = py.detach(|| PeriodicThread::spawn(config, |_| true))?;
        if let Some(Err(reason)) = inner.realtime() {
            let message = format!(
                "PeriodicThread: SCHED_FIFO priority {} refused ({reason}); running with normal scheduling",
                fifo_priority.unwrap_or_default()
            );
            let message = CString::new(message).expect("message has no NUL");
            PyErr::warn(py, &py.get_type::<PyRuntimeWarning>(), &message, 1)?;
        }
        Ok(PyPeriodicThread { inner })
    }

    /// The next tick: waits up to ``timeout_s`` (None: until one arrives), GIL released, Ctrl-C
    /// honoured. None on timeout, or when the loop has ended and every tick has been read.
    #[pyo3(signature = (timeout_s = None))]
    fn recv(&self, py: Python<'_>, timeout_s: Option<Real>) -> Result<Option<PyTick>> {
        let deadline = match timeout_s.map(|Real(t)| t) {
            None => None,
            // A deadline beyond what Instant can hold (1e19 s) is no deadline at all.
            Some(t) if t >= 0.0 && t.is_finite() => Duration::try_from_secs_f64(t)
                .ok()
                .and_then(|timeout| Instant::now().checked_add(timeout)),
            Some(t) if t == f64::INFINITY => None,
            Some(t) => {
                return Err(PyValueError::new_err(format!(
                    "timeout_s: expected a finite number >= 0 or None, got {t}"
                ))
                .into());
            }
        };
        let max_slice = Duration::from_nanos(MAX_SLICE_NS as u64);
        loop {
            let slice = deadline.map_or(max_slice, |d| {
                d.saturating_duration_since(Instant::now()).min(max_slice)
            });
            match py.detach(|| self.inner.recv_timeout(slice)) {
                Received::Tick(tick) => return Ok(Some(PyTick::from(&tick))),
                Received::Finished => return Ok(None),
                Received::Empty if deadline.is_some_and(|d| Instant::now() >= d) => {
                    return Ok(None);
                }
                Received::Empty => py.check_signals()?,
            }
        }
    }

    /// Every tick queued now, oldest first, without waiting.
    fn drain(&self) -> Vec<PyTick> {
        let mut ticks = Vec::new();
        while let Received::Tick(tick) = self.inner.try_recv() {
            ticks.push(PyTick::from(&tick));
        }
        ticks
    }

    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    /// Blocks for the next tick; StopIteration once the loop has ended and all ticks were read.
    fn __next__(&self, py: Python<'_>) -> Result<Option<PyTick>> {
        self.recv(py, None)
    }

    /// Ends the loop and joins its thread (GIL released); queued ticks stay readable.
    fn stop(&self, py: Python<'_>) {
        py.detach(|| self.inner.stop());
    }

    /// Same as ``stop()``.
    fn close(&self, py: Python<'_>) {
        self.stop(py);
    }

    fn __enter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    #[pyo3(signature = (*_exc))]
    fn __exit__(&self, py: Python<'_>, _exc: &Bound<'_, PyTuple>) {
        self.stop(py);
    }

    /// Lateness statistics (as ``Ticker.stats()``) plus ``dropped``: ticks the channel had no room for.
    fn stats<'py>(&self, py: Python<'py>) -> Result<Bound<'py, PyDict>> {
        let d = stats_dict(py, &self.inner.stats().snapshot())?;
        d.set_item("dropped", self.inner.dropped())?;
        Ok(d)
    }

    #[getter]
    fn dropped(&self) -> u64 {
        self.inner.dropped()
    }
    #[getter]
    fn running(&self) -> bool {
        self.inner.is_running()
    }
    /// None when no priority was requested, else whether SCHED_FIFO was granted.
    #[getter]
    fn realtime(&self) -> Option<bool> {
        self.inner.realtime().map(|r| r.is_ok())
    }
    #[getter]
    fn period_s(&self) -> f64 {
        self.inner.config().period_ns as f64 * 1e-9
    }
    #[getter]
    fn capacity(&self) -> usize {
        self.inner.config().capacity
    }
    fn __repr__(&self) -> String {
        format!(
            "PeriodicThread(period_s={}, running={}, ticks={}, dropped={})",
            self.period_s(),
            self.running(),
            self.inner.stats().ticks(),
            self.dropped()
        )
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyIncrementalPi>()?;
    m.add_class::<PyTick>()?;
    m.add_class::<PyTicker>()?;
    m.add_class::<PyPeriodicThread>()?;
    Ok(())
}
