//! Continuous visual servoing: the control tick's hot work on its own Rust thread, paced by the
//! loop clock ([`PeriodicThread`]), so that its timing does not depend on the Python interpreter.
//!
//! Python fills a latest-wins [`FrameMailbox`] with frame triples and sends the published targets
//! to the hexapod; everything between runs here, per tick and without allocating once warm:
//! take the newest complete triple (never one already used), track the 16 features (the bands
//! placed where the part's steady motion puts it: `FeatureTracker::update_at`), compute the
//! error `e = G (s* - s)` through the control matrix `G` Python supplies, refer it to the exposure
//! time (subtract the motion commanded since then, planned by the hexapod's motion law,
//! [`crate::motion`]), run the incremental PI step (times an optional [`AdaptiveGain`]) with its
//! per-tick clamp (the velocity bound) and publish the new absolute target with the tick's timing
//! in a bounded channel.
//!
//! The clamp scales the whole step down ([`Limit::Direction`]) rather than each DOF on its own, so
//! that successive targets stay on the line of the error: the hexapod's re-plan then goes on at
//! speed instead of slowing for a corner (`motion.rs`). It bounds the target's change by the
//! velocity times the periods since the last command, at most [`MAX_REACH`] of them: a tick
//! without a new frame does not slow the target down (on average the bound is the velocity), and
//! no target jumps further than two ticks' travel.
//!
//! A tick without a new frame publishes no command (never a stale one); after
//! `watchdog_periods` such ticks in a row, or on a measurement failure, the loop halts itself.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use super::adaptive::AdaptiveGain;
use super::periodic::{PeriodicConfig, PeriodicThread};
use super::pi::{IncrementalPi, Limit, MAX_DOF};
use super::ticker::{Clock, MonotonicClock, Overrun, Tick, TickStats};
use crate::error::{CoreError, CoreResult};
use crate::features::line::wrap_angle;
use crate::features::vector::{AnyImage, FeatureOptions, FeatureTracker};
use crate::image::{ImageView, Pixel};
use crate::motion::{AXES, MotionModel, MotionParams, Profile};

/// Number of features (paper eq. 11).
pub const FEATURES: usize = 16;
/// The angle features (theta1, theta2, alpha1, alpha2): their differences are wrapped (eq. 7).
const ANGLE_FEATURES: [usize; 4] = [4, 9, 11, 13];
/// Commanded plans kept for the latency compensation (about two seconds at 15 Hz).
const HISTORY: usize = 32;
/// The most periods one command's clamp spans (the ticks since the last command).
pub const MAX_REACH: u64 = 2;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Pixels of one frame, owned; reused from push to push (reallocated only when the size grows).
#[derive(Debug, Clone, PartialEq)]
enum Pixels {
    U8(Vec<u8>),
    U16(Vec<u16>),
}

#[derive(Debug, Clone, PartialEq)]
struct FrameBuffer {
    pixels: Pixels,
    width: usize,
    height: usize,
}

impl FrameBuffer {
    fn empty() -> Self {
        FrameBuffer {
            pixels: Pixels::U8(Vec::new()),
            width: 0,
            height: 0,
        }
    }

    /// Copies `image` row by row (its row stride may exceed its width).
    fn fill(&mut self, image: &AnyImage<'_>) {
        fn copy<T: Pixel>(dst: &mut Vec<T>, view: &ImageView<'_, T>) {
            dst.clear();
            for r in 0..view.height() {
                dst.extend_from_slice(view.row(r));
            }
        }
        match (image, &mut self.pixels) {
            (AnyImage::U8(v), Pixels::U8(dst)) => copy(dst, v),
            (AnyImage::U16(v), Pixels::U16(dst)) => copy(dst, v),
            (AnyImage::U8(v), slot) => {
                let mut dst = Vec::new();
                copy(&mut dst, v);
                *slot = Pixels::U8(dst);
            }
            (AnyImage::U16(v), slot) => {
                let mut dst = Vec::new();
                copy(&mut dst, v);
                *slot = Pixels::U16(dst);
            }
        }
        (self.width, self.height) = match image {
            AnyImage::U8(v) => (v.width(), v.height()),
            AnyImage::U16(v) => (v.width(), v.height()),
        };
    }

    fn view(&self) -> CoreResult<AnyImage<'_>> {
        Ok(match &self.pixels {
            Pixels::U8(d) => AnyImage::U8(ImageView::contiguous(d, self.width, self.height)?),
            Pixels::U16(d) => AnyImage::U16(ImageView::contiguous(d, self.width, self.height)?),
        })
    }
}

/// Three frames (microscopes 1, 2, 3) exposed together.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameTriple {
    frames: [FrameBuffer; 3],
    /// Mailbox sequence number, from 1 (0: never filled).
    pub seq: u64,
    /// When the triple was exposed (CLOCK_MONOTONIC ns; the mean of the three exposures).
    pub exposure_ns: i64,
}

impl FrameTriple {
    pub fn empty() -> Self {
        FrameTriple {
            frames: [
                FrameBuffer::empty(),
                FrameBuffer::empty(),
                FrameBuffer::empty(),
            ],
            seq: 0,
            exposure_ns: 0,
        }
    }
    fn views(&self) -> CoreResult<[AnyImage<'_>; 3]> {
        Ok([
            self.frames[0].view()?,
            self.frames[1].view()?,
            self.frames[2].view()?,
        ])
    }
}

#[derive(Debug)]
struct Ready {
    triple: FrameTriple,
    fresh: bool,
}

/// Latest-wins triple buffer: the producer fills its own buffer outside the shared lock, then
/// swaps it with the ready one; the consumer swaps the ready one with its own. Locks are held for
/// a swap only, so neither side waits on the other's copy or measurement. A ready triple replaced
/// before it was taken is counted as skipped.
#[derive(Debug)]
pub struct FrameMailbox {
    writer: Mutex<FrameTriple>,
    ready: Mutex<Ready>,
    pushed: AtomicU64,
    skipped: AtomicU64,
}

impl Default for FrameMailbox {
    fn default() -> Self {
        FrameMailbox {
            writer: Mutex::new(FrameTriple::empty()),
            ready: Mutex::new(Ready {
                triple: FrameTriple::empty(),
                fresh: false,
            }),
            pushed: AtomicU64::new(0),
            skipped: AtomicU64::new(0),
        }
    }
}

impl FrameMailbox {
    /// Publishes a triple exposed at `exposure_ns`; returns its sequence number.
    pub fn push(&self, images: [&AnyImage<'_>; 3], exposure_ns: i64) -> u64 {
        let mut writer = lock(&self.writer);
        for (buffer, image) in writer.frames.iter_mut().zip(images) {
            buffer.fill(image);
        }
        let seq = self.pushed.fetch_add(1, Relaxed) + 1;
        writer.seq = seq;
        writer.exposure_ns = exposure_ns;
        let mut ready = lock(&self.ready);
        std::mem::swap(&mut *writer, &mut ready.triple);
        if ready.fresh {
            self.skipped.fetch_add(1, Relaxed);
        }
        ready.fresh = true;
        seq
    }

    /// Swaps the newest untaken triple into `into`; false (and `into` untouched) when there is none.
    pub fn take(&self, into: &mut FrameTriple) -> bool {
        let mut ready = lock(&self.ready);
        if !ready.fresh {
            return false;
        }
        std::mem::swap(into, &mut ready.triple);
        ready.fresh = false;
        true
    }

    pub fn pushed(&self) -> u64 {
        self.pushed.load(Relaxed)
    }
    /// Triples replaced before any tick took them.
    pub fn skipped(&self) -> u64 {
        self.skipped.load(Relaxed)
    }
}

/// How the measured error is referred to the exposure time.
#[derive(Debug, Clone, PartialEq)]
pub enum Compensation {
    /// Use the error as measured (the loop overshoots through its own delay).
    Off,
    /// Subtract the motion commanded since the exposure: each target re-plans the hexapod's
    /// motion law ([`MotionModel`], the one the emulator runs) at system velocity `velocity`
    /// (mm/s), `delay_ns` after the command leaves (the controller's processing). DOF `i` is
    /// the law's pose axis `axes[i]` (0..6, X..W).
    Profile {
        params: MotionParams,
        axes: Vec<usize>,
        velocity: f64,
        delay_ns: i64,
    },
}

/// The commanded motion through the motion law: the newest plans in a fixed ring, each valid
/// from its start on. Times are seconds since `epoch_ns`.
#[derive(Debug)]
struct Commanded {
    model: MotionModel,
    axes: [usize; AXES],
    dof: usize,
    velocity: f64,
    delay_ns: i64,
    epoch_ns: i64,
    ring: Vec<Profile>,
    len: usize,
    head: usize,
}

impl Commanded {
    fn new(
        model: MotionModel,
        axes: &[usize],
        velocity: f64,
        delay_ns: i64,
        start: &[f64],
        now: i64,
    ) -> Self {
        let mut map = [0; AXES];
        map[..axes.len()].copy_from_slice(axes);
        let mut pose = [0.0; AXES];
        for (i, v) in start.iter().enumerate() {
            pose[map[i]] = *v;
        }
        Commanded {
            model,
            axes: map,
            dof: axes.len(),
            velocity,
            delay_ns,
            epoch_ns: now,
            ring: vec![model.at_rest(&pose, 0.0); HISTORY],
            len: 1,
            head: 0,
        }
    }

    fn seconds(&self, t_ns: i64) -> f64 {
        (t_ns - self.epoch_ns) as f64 * 1e-9
    }

    /// The modelled pose at `t_ns` (the oldest kept plan's before the history).
    fn at(&self, t_ns: i64, out: &mut [f64]) {
        let t = self.seconds(t_ns);
        for back in 0..self.len {
            let plan = &self.ring[(self.head + HISTORY - back) % HISTORY];
            if plan.start <= t || back + 1 == self.len {
                let pose = self.model.encoder(plan, t);
                for (o, axis) in out.iter_mut().zip(&self.axes[..self.dof]) {
                    *o = pose[*axis];
                }
                return;
            }
        }
    }

    /// The newest command actually left at `sent_ns`: re-plan it from then (a late send would
    /// otherwise make the model run ahead of the hexapod and the loop overshoot).
    fn retime_last(&mut self, sent_ns: i64) {
        if self.len < 2 {
            return;
        }
        let end = self.ring[self.head].end;
        self.head = (self.head + HISTORY - 1) % HISTORY;
        self.len -= 1;
        self.plan(sent_ns, &end);
    }

    /// A new target commanded at `sent_ns`: the law re-plans from the motion's state then.
    fn command(&mut self, sent_ns: i64, target: &[f64]) {
        let mut end = self.ring[self.head].end;
        for (v, axis) in target.iter().zip(&self.axes[..self.dof]) {
            end[*axis] = *v;
        }
        self.plan(sent_ns, &end);
    }

    fn plan(&mut self, sent_ns: i64, end: &[f64; AXES]) {
        let t = self.seconds(sent_ns + self.delay_ns);
        let plan = self
            .model
            .retarget(&self.ring[self.head], t, end, self.velocity);
        self.head = (self.head + 1) % HISTORY;
        self.len = (self.len + 1).min(HISTORY);
        self.ring[self.head] = plan;
    }
}

/// Everything the engine needs; `control` is `dof x 16`, row-major.
#[derive(Debug, Clone)]
pub struct ContinuousConfig {
    pub period_ns: i64,
    pub spin_ns: i64,
    pub fifo_priority: Option<i32>,
    pub features: FeatureOptions,
    pub dof: usize,
    pub control: Vec<f64>,
    pub goal: [f64; FEATURES],
    pub kp: Vec<f64>,
    pub ki: Vec<f64>,
    /// Per-tick bound of each DOF's target change (the velocity bound times the period), met by
    /// scaling the whole step ([`Limit::Direction`]), times the periods since the last command (at
    /// most [`MAX_REACH`]).
    pub limit: Vec<f64>,
    /// The absolute target the loop starts from (the hexapod's commanded pose, `dof` values).
    pub start_target: Vec<f64>,
    pub compensation: Compensation,
    /// Multiplies the PI step by `lambda(||e||_inf)` of the compensated error (mm, deg).
    pub adaptive_gain: Option<AdaptiveGain>,
    /// Per DOF (`dof` values >= 0): a compensated error within it on every DOF holds the target
    /// ([`Status::Hold`]) instead of stepping, so that single-frame noise near the goal does not
    /// keep the platform moving (each retarget is a move and its settling). None: always step.
    pub hold_band: Option<Vec<f64>>,
    /// Consecutive ticks without a new frame after which the loop halts (>= 1).
    pub watchdog_periods: u32,
    /// Decision channel capacity.
    pub capacity: usize,
}

/// What a tick decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// A new absolute target to send (the first one from the full-frame acquisition:
    /// [`Decision::acquired`]).
    Command,
    /// Measured, within the hold band: the target stays, nothing to send.
    Hold,
    /// No new frame since the last tick: nothing to send.
    NoFrame,
    /// The frame watchdog fired; the loop has halted.
    Watchdog,
    /// Measuring or controlling failed ([`ContinuousServo::failure`] says why); the loop has halted.
    Failed,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Command => "command",
            Status::Hold => "hold",
            Status::NoFrame => "no-frame",
            Status::Watchdog => "watchdog",
            Status::Failed => "failed",
        }
    }
}

/// One tick's record. Times are CLOCK_MONOTONIC ns; durations ns. Arrays hold `dof` (or 16) values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub tick: Tick,
    pub status: Status,
    /// When the decision was published.
    pub decided_ns: i64,
    /// `decided_ns - deadline`: the lateness of the control decision.
    pub lateness_ns: i64,
    /// The decision came after the next deadline.
    pub overrun: bool,
    pub frame_seq: u64,
    /// The features came from the full-frame search of the first triple (its decision is not in
    /// the decision statistics: the search is not the loop's steady work).
    pub acquired: bool,
    pub exposure_ns: i64,
    /// Taking the frame from the mailbox; measuring the features; error, PI and clamp.
    pub frame_wait_ns: i64,
    pub features_ns: i64,
    pub control_ns: i64,
    /// Triples skipped by the mailbox so far (replaced before a tick took them).
    pub skipped_frames: u64,
    /// Ticks so far that found no new frame.
    pub late_frames: u64,
    pub dof: usize,
    pub features: [f64; FEATURES],
    /// Microscope 2's two end-edge centres `[x, y, x, y]` (px), for a reconstruction of the pose.
    pub edges: [f64; 4],
    /// The motion law's pose of the DOFs at the exposure (NaN without the latency compensation).
    pub exposure_pose: [f64; MAX_DOF],
    /// `G (s* - s)` as measured, and referred to the latest target (what the PI sees).
    pub error: [f64; MAX_DOF],
    pub compensated: [f64; MAX_DOF],
    pub du: [f64; MAX_DOF],
    pub target: [f64; MAX_DOF],
    /// The adaptive gain's factor of this step (1 without one).
    pub gain: f64,
}

/// The outcome of reading the decision channel (returned by value: reading allocates nothing).
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)]
pub enum Next {
    Decision(Decision),
    Empty,
    Finished,
}

struct Shared {
    mailbox: FrameMailbox,
    /// (tick index + 1, send time) of the last command Python reports sent; 0: none yet.
    sent: Mutex<(u64, i64)>,
    control: Mutex<[f64; MAX_DOF * FEATURES]>,
    halted: AtomicBool,
    dropped: AtomicU64,
    failure: Mutex<Option<String>>,
    decision_stats: TickStats,
}

/// The per-tick state, owned by the loop thread.
struct Engine {
    shared: Arc<Shared>,
    tx: SyncSender<Decision>,
    tracker: FeatureTracker,
    triple: FrameTriple,
    pi: IncrementalPi,
    compensation: Option<Commanded>,
    adaptive_gain: Option<AdaptiveGain>,
    hold_band: Option<[f64; MAX_DOF]>,
    goal: [f64; FEATURES],
    target: [f64; MAX_DOF],
    dof: usize,
    period_ns: i64,
    watchdog: u32,
    without_frame: u32,
    late_frames: u64,
    started: bool,
    /// Tick index + 1 of the last command, and whether its send time was applied.
    last_command: u64,
    retimed: bool,
}

fn validate(config: &ContinuousConfig) -> CoreResult<()> {
    let dof = config.dof;
    if dof == 0 || dof > MAX_DOF {
        return Err(CoreError::value(
            "dof",
            format!("expected 1 to {MAX_DOF}, got {dof}"),
        ));
    }
    let lengths = [
        ("control", config.control.len(), dof * FEATURES),
        ("kp", config.kp.len(), dof),
        ("start_target", config.start_target.len(), dof),
        ("limit", config.limit.len(), dof),
    ];
    for (what, got, want) in lengths {
        if got != want {
            return Err(CoreError::shape(
                what,
                format!("{want} values"),
                got.to_string(),
            ));
        }
    }
    for (what, values) in [
        ("control", &config.control[..]),
        ("start_target", &config.start_target[..]),
        ("goal", &config.goal[..]),
    ] {
        crate::error::ensure_finite(what, values)?;
    }
    if config.watchdog_periods == 0 {
        return Err(CoreError::value("watchdog_periods", "expected >= 1"));
    }
    if let Some(band) = &config.hold_band {
        if band.len() != dof {
            return Err(CoreError::shape(
                "hold_band",
                format!("{dof} values"),
                band.len().to_string(),
            ));
        }
        if !band.iter().all(|b| b.is_finite() && *b >= 0.0) {
            return Err(CoreError::value(
                "hold_band",
                format!("expected finite values >= 0, got {band:?}"),
            ));
        }
    }
    if let Compensation::Profile {
        axes,
        velocity,
        delay_ns,
        ..
    } = &config.compensation
    {
        if axes.len() != dof {
            return Err(CoreError::shape(
                "axes",
                format!("{dof} values"),
                axes.len().to_string(),
            ));
        }
        for (i, a) in axes.iter().enumerate() {
            if *a >= AXES || axes[..i].contains(a) {
                return Err(CoreError::value(
                    "axes",
                    format!(
                        "expected distinct pose axes 0 to {}, got {axes:?}",
                        AXES - 1
                    ),
                ));
            }
        }
        if !(velocity.is_finite() && *velocity > 0.0) {
            return Err(CoreError::value(
                "velocity",
                format!("the system velocity must be finite and > 0, got {velocity}"),
            ));
        }
        if *delay_ns < 0 {
            return Err(CoreError::value("delay", "expected >= 0"));
        }
    }
    Ok(())
}

impl Engine {
    /// Publishes `d` as of now; returns that time.
    fn publish(&self, mut d: Decision) -> i64 {
        let now = MonotonicClock.now_ns();
        d.decided_ns = now;
        d.lateness_ns = now - d.tick.deadline_ns;
        d.overrun = d.lateness_ns >= self.period_ns;
        let start = d.tick.deadline_ns - d.tick.index as i64 * self.period_ns;
        // The acquisition searches whole frames once: not the loop's steady timing.
        if !d.acquired {
            self.shared.decision_stats.record(
                start,
                &Tick {
                    wake_ns: now,
                    lateness_ns: d.lateness_ns,
                    missed: u64::from(d.overrun),
                    ..d.tick
                },
            );
        }
        if let Err(TrySendError::Full(_)) = self.tx.try_send(d) {
            self.shared.dropped.fetch_add(1, Relaxed);
        }
        now
    }

    fn fail(&self, d: Decision, status: Status, message: String) -> bool {
        *lock(&self.shared.failure) = Some(message);
        self.shared.halted.store(true, Relaxed);
        self.publish(Decision { status, ..d });
        false
    }

    /// One tick; false ends the loop.
    fn tick(&mut self, tick: &Tick) -> bool {
        if self.shared.halted.load(Relaxed) {
            return false;
        }
        let mut d = Decision {
            tick: *tick,
            status: Status::NoFrame,
            decided_ns: 0,
            lateness_ns: 0,
            overrun: false,
            frame_seq: 0,
            acquired: false,
            exposure_ns: 0,
            frame_wait_ns: 0,
            features_ns: 0,
            control_ns: 0,
            skipped_frames: 0,
            late_frames: 0,
            dof: self.dof,
            features: [f64::NAN; FEATURES],
            edges: [f64::NAN; 4],
            exposure_pose: [f64::NAN; MAX_DOF],
            error: [f64::NAN; MAX_DOF],
            compensated: [f64::NAN; MAX_DOF],
            du: [0.0; MAX_DOF],
            target: self.target,
            gain: 1.0,
        };
        let clock = MonotonicClock;
        let t0 = clock.now_ns();
        let fresh = self.shared.mailbox.take(&mut self.triple);
        let t1 = clock.now_ns();
        d.frame_wait_ns = t1 - t0;
        d.skipped_frames = self.shared.mailbox.skipped();
        if !fresh {
            self.without_frame += 1;
            self.late_frames += 1;
            d.late_frames = self.late_frames;
            if self.without_frame >= self.watchdog && self.started {
                let message = format!(
                    "frame watchdog: no new frame for {} periods",
                    self.without_frame
                );
                return self.fail(d, Status::Watchdog, message);
            }
            self.publish(d);
            return true;
        }
        self.without_frame = 0;
        d.late_frames = self.late_frames;
        d.frame_seq = self.triple.seq;
        d.exposure_ns = self.triple.exposure_ns;
        let measured = self.triple.views().and_then(|views| {
            self.tracker
                .update_at([&views[0], &views[1], &views[2]], self.triple.exposure_ns)
        });
        let t2 = clock.now_ns();
        d.features_ns = t2 - t1;
        let features = match measured {
            Ok(f) => f,
            Err(e) => return self.fail(d, Status::Failed, format!("tick {}: {e}", tick.index)),
        };
        d.features = features.vector();
        let [e0, e1] = features.side.edges;
        d.edges = [e0.x, e0.y, e1.x, e1.y];
        // The first triple is a full-frame acquisition, acted on like any other: waiting for the
        // next one would cost a frame period before the first command.
        d.acquired = !self.started;
        self.started = true;
        let n = self.dof;
        let mut ds = [0.0; FEATURES];
        for (j, v) in ds.iter_mut().enumerate() {
            *v = self.goal[j] - d.features[j];
        }
        for j in ANGLE_FEATURES {
            ds[j] = wrap_angle(ds[j]);
        }
        {
            let g = lock(&self.shared.control);
            for i in 0..n {
                d.error[i] = (0..FEATURES).map(|j| g[i * FEATURES + j] * ds[j]).sum();
            }
        }
        d.compensated = d.error;
        if !self.retimed {
            let (index, sent_ns) = *lock(&self.shared.sent);
            if let Some(trajectory) = &mut self.compensation
                && index == self.last_command
            {
                trajectory.retime_last(sent_ns);
                self.retimed = true;
            }
        }
        if let Some(trajectory) = &self.compensation {
            trajectory.at(d.exposure_ns, &mut d.exposure_pose[..n]);
            let moves = self.target.iter().zip(&d.exposure_pose).map(|(t, s)| t - s);
            for (c, commanded) in d.compensated[..n].iter_mut().zip(moves) {
                *c -= commanded;
            }
        }
        if let Some(adaptive) = &self.adaptive_gain {
            let size = d.compensated[..n]
                .iter()
                .fold(0.0, |m: f64, v| m.max(v.abs()));
            d.gain = adaptive.value(size);
        }
        if let Some(band) = &self.hold_band
            && d.compensated[..n]
                .iter()
                .zip(band)
                .all(|(e, b)| e.abs() <= *b)
        {
            d.status = Status::Hold;
            d.control_ns = clock.now_ns() - t2;
            self.publish(d);
            return true;
        }
        let reach = if self.last_command == 0 {
            1
        } else {
            (tick.index + 1 - self.last_command).min(MAX_REACH)
        };
        if let Err(e) =
            self.pi
                .step_within(&d.compensated[..n], &mut d.du[..n], d.gain, reach as f64)
        {
            return self.fail(d, Status::Failed, format!("tick {}: {e}", tick.index));
        }
        for i in 0..n {
            self.target[i] += d.du[i];
        }
        d.target = self.target;
        d.status = Status::Command;
        d.control_ns = clock.now_ns() - t2;
        let decided_ns = self.publish(d);
        if let Some(trajectory) = &mut self.compensation {
            trajectory.command(decided_ns, &self.target[..n]);
        }
        self.last_command = tick.index + 1;
        self.retimed = false;
        true
    }
}

/// The continuous servo loop: a [`PeriodicThread`] running `Engine::tick`.
pub struct ContinuousServo {
    shared: Arc<Shared>,
    rx: Mutex<Receiver<Decision>>,
    thread: PeriodicThread,
    dof: usize,
}

impl ContinuousServo {
    pub fn start(config: ContinuousConfig) -> CoreResult<Self> {
        validate(&config)?;
        let dof = config.dof;
        let limit = config.limit.clone();
        let pi = IncrementalPi::new(&config.kp, &config.ki, Limit::Direction(&limit))?;
        if !(1..=super::periodic::MAX_CAPACITY).contains(&config.capacity) {
            return Err(CoreError::value(
                "capacity",
                format!(
                    "expected 1 to {} decisions, got {}",
                    super::periodic::MAX_CAPACITY,
                    config.capacity
                ),
            ));
        }
        let features = FeatureOptions {
            // Scoped threads per update would allocate on every tick.
            parallel: false,
            ..config.features
        };
        let tracker = FeatureTracker::new(&features)?;
        let mut control = [0.0; MAX_DOF * FEATURES];
        control[..dof * FEATURES].copy_from_slice(&config.control);
        let shared = Arc::new(Shared {
            mailbox: FrameMailbox::default(),
            sent: Mutex::new((0, 0)),
            control: Mutex::new(control),
            halted: AtomicBool::new(false),
            dropped: AtomicU64::new(0),
            failure: Mutex::new(None),
            decision_stats: TickStats::new(config.period_ns),
        });
        let (tx, rx) = mpsc::sync_channel(config.capacity);
        let now = MonotonicClock.now_ns();
        let compensation = match &config.compensation {
            Compensation::Off => None,
            Compensation::Profile {
                params,
                axes,
                velocity,
                delay_ns,
            } => Some(Commanded::new(
                MotionModel::new(*params)?,
                axes,
                *velocity,
                *delay_ns,
                &config.start_target,
                now,
            )),
        };
        let mut target = [0.0; MAX_DOF];
        target[..dof].copy_from_slice(&config.start_target);
        let hold_band = config.hold_band.as_ref().map(|band| {
            let mut b = [0.0; MAX_DOF];
            b[..dof].copy_from_slice(band);
            b
        });
        let mut engine = Engine {
            shared: Arc::clone(&shared),
            tx,
            tracker,
            triple: FrameTriple::empty(),
            pi,
            compensation,
            adaptive_gain: config.adaptive_gain,
            hold_band,
            goal: config.goal,
            target,
            dof,
            period_ns: config.period_ns,
            watchdog: config.watchdog_periods,
            without_frame: 0,
            late_frames: 0,
            started: false,
            last_command: 0,
            retimed: true,
        };
        let thread = PeriodicThread::spawn(
            PeriodicConfig {
                period_ns: config.period_ns,
                // A late tick acts on the newest frame at once; missed deadlines are not replayed.
                overrun: Overrun::Skip,
                spin_ns: config.spin_ns,
                count: None,
                // The loop's own tick reports are not read: its statistics are what matter.
                capacity: 1,
                fifo_priority: config.fifo_priority,
            },
            move |tick| engine.tick(tick),
        )?;
        Ok(ContinuousServo {
            shared,
            rx: Mutex::new(rx),
            thread,
            dof,
        })
    }

    pub fn dof(&self) -> usize {
        self.dof
    }
    pub fn mailbox(&self) -> &FrameMailbox {
        &self.shared.mailbox
    }
    /// Replaces the control matrix (`dof x 16`, row-major) from the next tick on (e.g. Broyden).
    pub fn set_control(&self, control: &[f64]) -> CoreResult<()> {
        if control.len() != self.dof * FEATURES {
            return Err(CoreError::shape(
                "control",
                format!("{} values", self.dof * FEATURES),
                control.len().to_string(),
            ));
        }
        crate::error::ensure_finite("control", control)?;
        lock(&self.shared.control)[..control.len()].copy_from_slice(control);
        Ok(())
    }
    /// Reports that the command of tick `index` left at `sent_ns` (CLOCK_MONOTONIC): the latency
    /// compensation re-plans that command from then, at the next tick.
    pub fn sent(&self, index: u64, sent_ns: i64) {
        *lock(&self.shared.sent) = (index + 1, sent_ns);
    }

    /// The loop clock's wake-up statistics.
    pub fn tick_stats(&self) -> &TickStats {
        self.thread.stats()
    }
    /// Lateness of the published decisions past their deadlines (the acquisition excluded).
    pub fn decision_stats(&self) -> &TickStats {
        &self.shared.decision_stats
    }
    /// Decisions that did not fit in the channel.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Relaxed)
    }
    pub fn is_running(&self) -> bool {
        self.thread.is_running()
    }
    pub fn halted(&self) -> bool {
        self.shared.halted.load(Relaxed)
    }
    /// Why the loop halted itself, if it did.
    pub fn failure(&self) -> Option<String> {
        lock(&self.shared.failure).clone()
    }
    pub fn realtime(&self) -> Option<&Result<(), String>> {
        self.thread.realtime()
    }

    /// The next decision within `timeout`. After [`Self::halt`] nothing more is returned.
    pub fn recv_timeout(&self, timeout: Duration) -> Next {
        let rx = lock(&self.rx);
        match rx.recv_timeout(timeout) {
            Ok(d) => Next::Decision(d),
            Err(RecvTimeoutError::Timeout) => Next::Empty,
            Err(RecvTimeoutError::Disconnected) => Next::Finished,
        }
    }

    /// The next queued decision, without waiting.
    pub fn try_recv(&self) -> Next {
        let rx = lock(&self.rx);
        match rx.try_recv() {
            Ok(d) => Next::Decision(d),
            Err(TryRecvError::Empty) => Next::Empty,
            Err(TryRecvError::Disconnected) => Next::Finished,
        }
    }

    /// Ends the loop and joins its thread; queued decisions stay readable.
    pub fn stop(&self) {
        self.thread.stop();
    }

    /// Ends the loop and discards every queued decision: no command leaves after a halt.
    pub fn halt(&self) {
        self.shared.halted.store(true, Relaxed);
        self.thread.stop();
        let rx = lock(&self.rx);
        while rx.try_recv().is_ok() {}
    }
}

#[cfg(test)]
mod tests;
