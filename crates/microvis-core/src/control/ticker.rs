//! The fixed-rate loop clock: absolute deadlines `start + k * period` on CLOCK_MONOTONIC (no drift),
//! a coarse `clock_nanosleep(TIMER_ABSTIME)` to `deadline - spin` followed by a short spin, an
//! overrun policy, and lateness statistics kept without allocating per tick. The waiting thread
//! asks for 1 ns timer slack and a short scheduler slice ([`Clock::prepare_thread`]), so that
//! it wakes on time and, on a busy CPU, gets it at once.
//!
//! The wait is split into bounded slices ([`LoopClock::wait_slice`]) so that a caller can check for
//! Ctrl-C or a stop request between slices; planning ([`LoopClock::begin`]) has no side effect, so
//! an interrupted wait leaves the schedule and statistics as they were.

use std::cell::Cell;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering::Relaxed};

use crate::error::{CoreError, CoreResult};

const NS_PER_S: f64 = 1e9;
/// Shortest accepted period: below this every tick is an overrun on a general-purpose kernel.
pub const MIN_PERIOD_NS: i64 = 1_000;
/// Longest accepted period (one day): anything longer is a unit mistake.
pub const MAX_PERIOD_NS: i64 = 86_400 * 1_000_000_000;
/// Longest accepted spin before each deadline.
pub const MAX_SPIN_NS: i64 = 1_000_000_000;
/// Longest coarse sleep between checks for Ctrl-C or a stop request.
pub const MAX_SLICE_NS: i64 = 50_000_000;

/// A period in seconds as nanoseconds, refused (naming `what`) when non-finite or out of range.
pub fn period_ns_from_secs(what: &str, seconds: f64) -> CoreResult<i64> {
    if !seconds.is_finite() {
        return Err(CoreError::non_finite(what));
    }
    let ns = (seconds * NS_PER_S).round();
    if !(MIN_PERIOD_NS as f64..=MAX_PERIOD_NS as f64).contains(&ns) {
        return Err(CoreError::value(
            what,
            format!("expected a period between 1e-6 s and 86400 s, got {seconds} s"),
        ));
    }
    Ok(ns as i64)
}

/// A spin duration in seconds as nanoseconds: finite, 0 to 1 s.
pub fn spin_ns_from_secs(what: &str, seconds: f64) -> CoreResult<i64> {
    if !seconds.is_finite() {
        return Err(CoreError::non_finite(what));
    }
    let ns = (seconds * NS_PER_S).round();
    if !(0.0..=MAX_SPIN_NS as f64).contains(&ns) {
        return Err(CoreError::value(
            what,
            format!("expected 0 to 1 s, got {seconds} s"),
        ));
    }
    Ok(ns as i64)
}

/// What to do with deadlines that passed while the loop body was still running.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overrun {
    /// Drop the missed deadlines; wait for the next future one on the same grid.
    Skip,
    /// Return immediately, once per missed deadline, until the loop is back on time.
    CatchUp,
}

impl Overrun {
    pub fn parse(what: &str, name: &str) -> CoreResult<Self> {
        match name {
            "skip" => Ok(Overrun::Skip),
            "catch_up" => Ok(Overrun::CatchUp),
            _ => Err(CoreError::value(
                what,
                format!("expected \"skip\" or \"catch_up\", got {name:?}"),
            )),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Overrun::Skip => "skip",
            Overrun::CatchUp => "catch_up",
        }
    }
}

/// The deadline a wait is heading for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    /// Grid index k of the deadline `start + k * period`.
    pub index: u64,
    pub deadline_ns: i64,
    /// Deadlines missed by the time this one was planned (skipped ones, or this one when late).
    pub missed: u64,
}

/// One completed tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    pub index: u64,
    pub deadline_ns: i64,
    pub wake_ns: i64,
    /// `wake_ns - deadline_ns` (>= 0 with a real clock).
    pub lateness_ns: i64,
    pub missed: u64,
}

/// The deadline grid and its overrun policy (pure arithmetic, no clock).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schedule {
    period_ns: i64,
    policy: Overrun,
    start_ns: Option<i64>,
    next_index: u64,
}

impl Schedule {
    pub fn new(period_ns: i64, policy: Overrun) -> Self {
        Schedule {
            period_ns,
            policy,
            start_ns: None,
            next_index: 0,
        }
    }

    pub fn period_ns(&self) -> i64 {
        self.period_ns
    }
    pub fn policy(&self) -> Overrun {
        self.policy
    }
    pub fn start_ns(&self) -> Option<i64> {
        self.start_ns
    }

    pub fn deadline_ns(&self, start_ns: i64, index: u64) -> i64 {
        start_ns + index as i64 * self.period_ns
    }

    /// The next deadline as seen at `now_ns`. The first call starts the grid at `now_ns`.
    /// Nothing changes until [`Schedule::commit`], so planning twice gives the same answer.
    pub fn plan(&mut self, now_ns: i64) -> Plan {
        let start = *self.start_ns.get_or_insert(now_ns);
        let index = self.next_index;
        let deadline_ns = self.deadline_ns(start, index);
        if deadline_ns >= now_ns {
            return Plan {
                index,
                deadline_ns,
                missed: 0,
            };
        }
        match self.policy {
            Overrun::CatchUp => Plan {
                index,
                deadline_ns,
                missed: 1,
            },
            Overrun::Skip => {
                // First grid point at or after now.
                let elapsed = now_ns - start;
                let future = (elapsed + self.period_ns - 1) / self.period_ns;
                let future = future as u64;
                Plan {
                    index: future,
                    deadline_ns: self.deadline_ns(start, future),
                    missed: future - index,
                }
            }
        }
    }

    /// The tick `plan` was served: the next plan heads for the grid point after it.
    pub fn commit(&mut self, plan: &Plan) {
        self.next_index = plan.index + 1;
    }

    /// Forget the grid; the next plan starts a new one.
    pub fn reset(&mut self) {
        self.start_ns = None;
        self.next_index = 0;
    }
}

/// A monotonic clock that can sleep until an absolute time.
pub trait Clock: Sync {
    fn now_ns(&self) -> i64;
    /// Sleeps until `deadline_ns`; false when woken early by a signal.
    fn sleep_until_ns(&self, deadline_ns: i64) -> bool;
    /// Tunes the calling thread for waits that end in a spin of `spin_ns` (called before every
    /// wait; the real clock does the work once per thread and spin).
    fn prepare_thread(&self, _spin_ns: i64) {}
}

/// CLOCK_MONOTONIC (the clock of Python's `time.monotonic()` and `time.perf_counter()` on Linux).
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> i64 {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: ts is a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
        ts.tv_sec * 1_000_000_000 + ts.tv_nsec
    }

    fn sleep_until_ns(&self, deadline_ns: i64) -> bool {
        let ts = libc::timespec {
            tv_sec: deadline_ns.div_euclid(1_000_000_000),
            tv_nsec: deadline_ns.rem_euclid(1_000_000_000),
        };
        // SAFETY: ts is a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        rc != libc::EINTR
    }

    fn prepare_thread(&self, spin_ns: i64) {
        PREPARED_FOR_SPIN.with(|prepared| {
            if prepared.get() != Some(spin_ns) {
                // SAFETY: PR_SET_TIMERSLACK takes one integer argument and only affects this
                // thread. Timer slack is per thread (default 50 us, by which clock_nanosleep
                // may wake late): 1 ns.
                unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
                request_short_slice(spin_ns);
                prepared.set(Some(spin_ns));
            }
        });
    }
}

thread_local! {
    /// The spin this thread's timer slack and slice were set for.
    static PREPARED_FOR_SPIN: Cell<Option<i64>> = const { Cell::new(None) };
}

/// What a loop thread runs per tick besides its spin, for the slice request.
const BODY_MARGIN_NS: u64 = 50_000;

/// Asks the scheduler for an EEVDF slice (`sched_attr::sched_runtime`) of about what the waiting
/// thread runs per tick: the spin plus a margin. Since Linux 6.12 a task with a shorter slice than
/// the running one preempts it on wake-up, and is not preempted by longer-slice tasks waking
/// during its spin; with the default slice a woken loop thread on a busy CPU can wait for the
/// next scheduler tick (4 ms at HZ=250). The kernel clamps the request to 0.1-100 ms; older
/// kernels ignore it for SCHED_OTHER. Policy and nice value are kept; a thread that is not
/// SCHED_OTHER (e.g. SCHED_FIFO) is left alone. A refusal leaves the thread as it was.
fn request_short_slice(spin_ns: i64) {
    let Ok(mut attr) = thread_sched_attr() else {
        return;
    };
    if attr.sched_policy != libc::SCHED_OTHER as u32 {
        return;
    }
    attr.sched_runtime = spin_ns.max(0) as u64 + BODY_MARGIN_NS;
    // SAFETY: attr is a valid sched_attr of `attr.size` bytes read back from this thread; only the
    // slice changed.
    unsafe { libc::syscall(libc::SYS_sched_setattr, 0, &attr, 0) };
}

/// The calling thread's scheduling attributes (`sched_getattr`).
fn thread_sched_attr() -> std::io::Result<libc::sched_attr> {
    let size = std::mem::size_of::<libc::sched_attr>() as u32;
    let mut attr = libc::sched_attr {
        size,
        sched_policy: 0,
        sched_flags: 0,
        sched_nice: 0,
        sched_priority: 0,
        sched_runtime: 0,
        sched_deadline: 0,
        sched_period: 0,
    };
    // SAFETY: attr is a writable sched_attr of `size` bytes; pid 0 is the calling thread.
    let got = unsafe { libc::syscall(libc::SYS_sched_getattr, 0, &mut attr, size, 0) };
    if got != 0 {
        return Err(std::io::Error::last_os_error());
    }
    attr.size = size; // the kernel writes back the size it knows
    Ok(attr)
}

/// Lateness histogram: exact below 128 ns, then 64 buckets per octave (<= 1.6 % relative width),
/// up to 2^40 ns (~18 min); larger values land in the top bucket. Percentiles report a bucket's
/// upper edge (never below the true value), capped at the exact maximum.
const SUB_BITS: u32 = 7;
const HALF: u64 = 1 << (SUB_BITS - 1);
const TOP_BIT: u32 = 40;
const BUCKETS: usize = ((TOP_BIT - SUB_BITS + 2) as usize) * HALF as usize;

fn bucket_of(value_ns: u64) -> usize {
    let v = value_ns.min((1u64 << TOP_BIT) - 1);
    if v < (1 << SUB_BITS) {
        return v as usize;
    }
    let magnitude = 63 - v.leading_zeros();
    let shift = magnitude - SUB_BITS + 1;
    (shift as u64 * HALF + (v >> shift)) as usize
}

fn bucket_upper_ns(bucket: usize) -> u64 {
    let b = bucket as u64;
    if b < (1 << SUB_BITS) {
        return b;
    }
    let shift = b / HALF - 1;
    let top = b - shift * HALF;
    ((top + 1) << shift) - 1
}

/// Statistics of a loop's ticks, updated lock-free (relaxed atomics) so that another thread can
/// read them while the loop runs. Allocated once; recording a tick never allocates.
#[derive(Debug)]
pub struct TickStats {
    period_ns: i64,
    ticks: AtomicU64,
    overruns: AtomicU64,
    lateness_sum_ns: AtomicU64,
    lateness_max_ns: AtomicU64,
    start_ns: AtomicI64,
    last_index: AtomicU64,
    last_wake_ns: AtomicI64,
    histogram: Box<[AtomicU64]>,
}

/// A copy of [`TickStats`] in seconds; lateness figures are NaN before the first tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatsSnapshot {
    pub ticks: u64,
    pub overruns: u64,
    pub period_s: f64,
    pub mean_s: f64,
    pub p50_s: f64,
    pub p90_s: f64,
    pub p99_s: f64,
    pub p999_s: f64,
    pub max_s: f64,
    /// Last wake time minus the first deadline.
    pub elapsed_s: f64,
    /// `elapsed_s - last_index * period_s`: how far the loop sits from its ideal grid.
    pub drift_s: f64,
}

impl TickStats {
    pub fn new(period_ns: i64) -> Self {
        TickStats {
            period_ns,
            ticks: AtomicU64::new(0),
            overruns: AtomicU64::new(0),
            lateness_sum_ns: AtomicU64::new(0),
            lateness_max_ns: AtomicU64::new(0),
            start_ns: AtomicI64::new(0),
            last_index: AtomicU64::new(0),
            last_wake_ns: AtomicI64::new(0),
            histogram: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
        }
    }

    pub fn record(&self, start_ns: i64, tick: &Tick) {
        let late = tick.lateness_ns.max(0) as u64;
        self.histogram[bucket_of(late)].fetch_add(1, Relaxed);
        self.lateness_sum_ns.fetch_add(late, Relaxed);
        self.lateness_max_ns.fetch_max(late, Relaxed);
        self.overruns.fetch_add(tick.missed, Relaxed);
        self.start_ns.store(start_ns, Relaxed);
        self.last_index.store(tick.index, Relaxed);
        self.last_wake_ns.store(tick.wake_ns, Relaxed);
        self.ticks.fetch_add(1, Relaxed);
    }

    pub fn reset(&self) {
        for counter in [
            &self.ticks,
            &self.overruns,
            &self.lateness_sum_ns,
            &self.lateness_max_ns,
            &self.last_index,
        ] {
            counter.store(0, Relaxed);
        }
        self.start_ns.store(0, Relaxed);
        self.last_wake_ns.store(0, Relaxed);
        for bucket in self.histogram.iter() {
            bucket.store(0, Relaxed);
        }
    }

    pub fn ticks(&self) -> u64 {
        self.ticks.load(Relaxed)
    }

    /// Lateness (ns) below which a fraction `q` of the ticks fall, from the histogram.
    fn quantile_ns(&self, counts: &[u64], total: u64, max_ns: u64, q: f64) -> u64 {
        let rank = ((q * total as f64).ceil() as u64).clamp(1, total);
        let mut seen = 0;
        for (bucket, &count) in counts.iter().enumerate() {
            seen += count;
            if seen >= rank {
                return bucket_upper_ns(bucket).min(max_ns);
            }
        }
        max_ns
    }

    pub fn snapshot(&self) -> StatsSnapshot {
        let counts: Vec<u64> = self.histogram.iter().map(|b| b.load(Relaxed)).collect();
        let total: u64 = counts.iter().sum();
        let max_ns = self.lateness_max_ns.load(Relaxed);
        let secs = |ns: u64| ns as f64 / NS_PER_S;
        let quantile = |q| {
            if total == 0 {
                f64::NAN
            } else {
                secs(self.quantile_ns(&counts, total, max_ns, q))
            }
        };
        let ticks = self.ticks.load(Relaxed);
        let (elapsed_s, drift_s) = if ticks == 0 {
            (f64::NAN, f64::NAN)
        } else {
            let elapsed = self.last_wake_ns.load(Relaxed) - self.start_ns.load(Relaxed);
            let ideal = self.last_index.load(Relaxed) as i64 * self.period_ns;
            (
                elapsed as f64 / NS_PER_S,
                (elapsed - ideal) as f64 / NS_PER_S,
            )
        };
        StatsSnapshot {
            ticks,
            overruns: self.overruns.load(Relaxed),
            period_s: self.period_ns as f64 / NS_PER_S,
            mean_s: if total == 0 {
                f64::NAN
            } else {
                self.lateness_sum_ns.load(Relaxed) as f64 / total as f64 / NS_PER_S
            },
            p50_s: quantile(0.50),
            p90_s: quantile(0.90),
            p99_s: quantile(0.99),
            p999_s: quantile(0.999),
            max_s: if total == 0 { f64::NAN } else { secs(max_ns) },
            elapsed_s,
            drift_s,
        }
    }
}

/// A schedule driven by a clock: plan, wait in slices, then record the tick.
#[derive(Debug)]
pub struct LoopClock<C: Clock = MonotonicClock> {
    clock: C,
    schedule: Schedule,
    spin_ns: i64,
    count: Option<u64>,
    stats: std::sync::Arc<TickStats>,
}

impl<C: Clock> LoopClock<C> {
    /// `count`: stop after that many ticks (None: unbounded).
    pub fn new(
        clock: C,
        period_ns: i64,
        policy: Overrun,
        spin_ns: i64,
        count: Option<u64>,
    ) -> Self {
        LoopClock {
            clock,
            schedule: Schedule::new(period_ns, policy),
            spin_ns,
            count,
            stats: std::sync::Arc::new(TickStats::new(period_ns)),
        }
    }

    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }
    pub fn spin_ns(&self) -> i64 {
        self.spin_ns
    }
    pub fn count(&self) -> Option<u64> {
        self.count
    }
    pub fn stats(&self) -> &std::sync::Arc<TickStats> {
        &self.stats
    }

    /// True once `count` ticks have been served.
    pub fn finished(&self) -> bool {
        self.count.is_some_and(|n| self.stats.ticks() >= n)
    }

    /// The deadline to wait for now (starts the grid on the first call).
    pub fn begin(&mut self) -> Plan {
        let now = self.clock.now_ns();
        self.schedule.plan(now)
    }

    /// Waits towards `plan`'s deadline for at most `max_slice_ns` of coarse sleep; true when the
    /// deadline has been reached (after the final spin), false to let the caller check signals.
    pub fn wait_slice(&self, plan: &Plan, max_slice_ns: i64) -> bool {
        self.clock.prepare_thread(self.spin_ns);
        let coarse_until = plan.deadline_ns - self.spin_ns;
        let now = self.clock.now_ns();
        if now < coarse_until {
            let target = coarse_until.min(now.saturating_add(max_slice_ns));
            let slept_through = self.clock.sleep_until_ns(target);
            if !slept_through || target < coarse_until {
                return false;
            }
        }
        while self.clock.now_ns() < plan.deadline_ns {
            std::hint::spin_loop();
        }
        true
    }

    /// Records the tick `plan` was waiting for, as of now.
    pub fn finish(&mut self, plan: Plan) -> Tick {
        let wake_ns = self.clock.now_ns();
        let tick = Tick {
            index: plan.index,
            deadline_ns: plan.deadline_ns,
            wake_ns,
            lateness_ns: wake_ns - plan.deadline_ns,
            missed: plan.missed,
        };
        self.schedule.commit(&plan);
        let start = self.schedule.start_ns().unwrap_or(plan.deadline_ns);
        self.stats.record(start, &tick);
        tick
    }

    /// Waits for the next tick, asking `keep_going` between slices; None when it says stop.
    pub fn wait(
        &mut self,
        max_slice_ns: i64,
        mut keep_going: impl FnMut() -> bool,
    ) -> Option<Tick> {
        let plan = self.begin();
        while !self.wait_slice(&plan, max_slice_ns) {
            if !keep_going() {
                return None;
            }
        }
        Some(self.finish(plan))
    }

    /// Starts a new grid at the next wait and clears the statistics.
    pub fn reset(&mut self) {
        self.schedule.reset();
        self.stats.reset();
    }
}

/// The calling thread's (policy, nice, slice in ns), for tests.
#[cfg(test)]
pub(crate) fn thread_sched() -> (u32, i32, u64) {
    let attr = thread_sched_attr().expect("sched_getattr");
    (attr.sched_policy, attr.sched_nice, attr.sched_runtime)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicBool;

    /// A clock that only moves when told to: sleeping jumps to the target (plus a set lateness).
    #[derive(Default)]
    struct FakeClock {
        now: AtomicI64,
        oversleep: AtomicI64,
        interrupt_next: AtomicBool,
    }
    impl FakeClock {
        fn advance(&self, ns: i64) {
            self.now.fetch_add(ns, Relaxed);
        }
    }
    impl Clock for FakeClock {
        fn now_ns(&self) -> i64 {
            self.now.load(Relaxed)
        }
        fn sleep_until_ns(&self, deadline_ns: i64) -> bool {
            if self.interrupt_next.swap(false, Relaxed) {
                return false;
            }
            let wake = deadline_ns + self.oversleep.load(Relaxed);
            self.now.fetch_max(wake, Relaxed);
            true
        }
    }

    const P: i64 = 1_000_000;

    fn ticker(policy: Overrun) -> LoopClock<FakeClock> {
        LoopClock::new(FakeClock::default(), P, policy, 0, None)
    }

    fn next(t: &mut LoopClock<FakeClock>) -> Tick {
        t.wait(i64::MAX, || true).unwrap()
    }

    #[test]
    fn deadlines_are_absolute_on_the_grid() {
        let mut t = ticker(Overrun::Skip);
        t.clock.now.store(5_000, Relaxed);
        t.clock.oversleep.store(300, Relaxed);
        let first = next(&mut t);
        assert_eq!(
            (first.index, first.deadline_ns, first.lateness_ns),
            (0, 5_000, 0)
        );
        for k in 1..=100u64 {
            t.clock.advance(400_000); // loop body
            let tick = next(&mut t);
            assert_eq!(tick.index, k);
            assert_eq!(
                tick.deadline_ns,
                5_000 + k as i64 * P,
                "no drift at tick {k}"
            );
            assert_eq!(tick.lateness_ns, 300);
        }
        let s = t.stats.snapshot();
        assert_eq!((s.ticks, s.overruns), (101, 0));
        assert!((s.drift_s - 300e-9).abs() < 1e-15);
    }

    #[test]
    fn skip_drops_missed_deadlines_and_realigns() {
        let mut t = ticker(Overrun::Skip);
        next(&mut t); // tick 0 at 0
        t.clock.advance(2 * P + P / 2); // body overruns: deadlines 1 and 2 pass
        let tick = next(&mut t);
        assert_eq!((tick.index, tick.deadline_ns, tick.missed), (3, 3 * P, 2));
        assert_eq!(next(&mut t).index, 4);
        assert_eq!(t.stats.snapshot().overruns, 2);
    }

    #[test]
    fn skip_on_an_exact_deadline_is_not_an_overrun() {
        let mut t = ticker(Overrun::Skip);
        next(&mut t);
        t.clock.advance(P);
        let tick = next(&mut t);
        assert_eq!((tick.index, tick.missed, tick.lateness_ns), (1, 0, 0));
    }

    #[test]
    fn catch_up_returns_immediately_until_back_on_time() {
        let mut t = ticker(Overrun::CatchUp);
        next(&mut t);
        t.clock.advance(2 * P + P / 2);
        let late1 = next(&mut t);
        assert_eq!(
            (late1.index, late1.missed, late1.lateness_ns),
            (1, 1, P + P / 2)
        );
        let late2 = next(&mut t);
        assert_eq!(
            (late2.index, late2.missed, late2.lateness_ns),
            (2, 1, P / 2)
        );
        assert_eq!(
            t.clock.now_ns(),
            2 * P + P / 2,
            "caught-up ticks do not wait"
        );
        let on_time = next(&mut t);
        assert_eq!(
            (on_time.index, on_time.missed, on_time.wake_ns),
            (3, 0, 3 * P)
        );
        assert_eq!(t.stats.snapshot().overruns, 2);
    }

    #[test]
    fn interrupted_wait_changes_nothing() {
        let mut t = ticker(Overrun::Skip);
        next(&mut t);
        t.clock.interrupt_next.store(true, Relaxed);
        assert!(t.wait(i64::MAX, || false).is_none());
        assert_eq!(t.stats.ticks(), 1);
        assert_eq!(next(&mut t).deadline_ns, P);
    }

    #[test]
    fn waits_in_slices_of_bounded_length() {
        let mut t = ticker(Overrun::Skip);
        next(&mut t);
        let mut slices = 0;
        let tick = t
            .wait(P / 4, || {
                slices += 1;
                true
            })
            .unwrap();
        assert_eq!(
            slices, 3,
            "a period in quarter slices checks in between three times"
        );
        assert_eq!(tick.wake_ns, P);
    }

    #[test]
    fn count_and_reset() {
        let mut t = LoopClock::new(FakeClock::default(), P, Overrun::Skip, 0, Some(2));
        next(&mut t);
        assert!(!t.finished());
        next(&mut t);
        assert!(t.finished());
        t.clock.advance(10 * P + 7);
        t.reset();
        assert!(!t.finished());
        let restart = t.clock.now_ns();
        let tick = next(&mut t);
        assert_eq!((tick.index, tick.deadline_ns), (0, restart));
        assert_eq!(t.stats.snapshot().ticks, 1);
    }

    #[test]
    fn histogram_buckets_are_contiguous_and_tight() {
        let mut previous = 0;
        for v in (0..200_000u64).chain([1 << 30, (1 << 40) - 1]) {
            let b = bucket_of(v);
            assert!(b >= previous && b < BUCKETS);
            assert!(bucket_upper_ns(b) >= v);
            assert!(bucket_upper_ns(b) as f64 <= v as f64 * (1.0 + 1.0 / 64.0) + 1.0);
            previous = b;
        }
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
    }

    #[test]
    fn percentiles_of_known_data() {
        let stats = TickStats::new(P);
        // Lateness 1..=1000 us, one tick each.
        for k in 1..=1000u64 {
            let late = k as i64 * 1_000;
            let tick = Tick {
                index: k,
                deadline_ns: k as i64 * P,
                wake_ns: k as i64 * P + late,
                lateness_ns: late,
                missed: 0,
            };
            stats.record(0, &tick);
        }
        let s = stats.snapshot();
        let close = |got: f64, want: f64| (got - want).abs() <= want / 64.0;
        assert!(close(s.p50_s, 500e-6), "p50 {}", s.p50_s);
        assert!(close(s.p90_s, 900e-6), "p90 {}", s.p90_s);
        assert!(close(s.p99_s, 990e-6), "p99 {}", s.p99_s);
        assert_eq!(s.max_s, 1e-3);
        assert!((s.mean_s - 500.5e-6).abs() < 1e-12);
        assert!(
            s.p50_s >= 500e-6 && s.p99_s >= 990e-6,
            "upper edges never under-report"
        );
        assert!((s.drift_s - 1e-3).abs() < 1e-12);
        stats.reset();
        let empty = stats.snapshot();
        assert_eq!(empty.ticks, 0);
        assert!(empty.p99_s.is_nan() && empty.max_s.is_nan());
    }

    #[test]
    fn validates_periods_and_spins() {
        assert_eq!(period_ns_from_secs("period_s", 0.001).unwrap(), 1_000_000);
        for bad in [0.0, -1.0, 1e-7, 1e6, f64::NAN, f64::INFINITY] {
            assert!(
                period_ns_from_secs("period_s", bad)
                    .unwrap_err()
                    .to_string()
                    .starts_with("period_s:")
            );
        }
        assert_eq!(spin_ns_from_secs("spin_s", 0.0).unwrap(), 0);
        assert!(spin_ns_from_secs("spin_s", -1e-6).is_err());
        assert!(
            Overrun::parse("overrun", "later")
                .unwrap_err()
                .to_string()
                .contains("catch_up")
        );
    }

    #[test]
    fn waiting_threads_get_fine_timer_slack_and_a_slice_of_their_spin() {
        std::thread::spawn(|| {
            let (policy, nice, _) = thread_sched();
            // SAFETY: PR_GET_TIMERSLACK takes no further arguments and reads this thread's value.
            let slack = || unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
            for spin_ns in [100_000, 300_000] {
                MonotonicClock.prepare_thread(spin_ns);
                assert_eq!(slack(), 1);
                let (policy_after, nice_after, slice) = thread_sched();
                assert_eq!(
                    (policy_after, nice_after),
                    (policy, nice),
                    "policy and nice kept"
                );
                // Linux >= 6.12 reports the requested slice (spin + 50 us); older ones ignore it.
                let want = spin_ns as u64 + BODY_MARGIN_NS;
                assert!(
                    slice == want || slice == 0,
                    "slice {slice} ns for spin {spin_ns}"
                );
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn monotonic_clock_sleeps_to_absolute_deadlines() {
        let clock = MonotonicClock;
        let deadline = clock.now_ns() + 2_000_000;
        assert!(clock.sleep_until_ns(deadline));
        assert!(clock.now_ns() >= deadline);
    }
}
