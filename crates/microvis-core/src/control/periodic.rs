//! A pure-Rust periodic loop on its own OS thread. It ticks on the same absolute-deadline clock as
//! the Python-driven ticker, runs an optional Rust body, and reports every tick through a bounded
//! channel: when the reader falls behind, ticks are dropped and counted, never waited for. The
//! thread never touches Python, so it is unaffected by the GIL and by interpreter shutdown.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use super::ticker::{LoopClock, MAX_SLICE_NS, MonotonicClock, Overrun, Tick, TickStats};
use crate::error::{CoreError, CoreResult};

/// Largest telemetry channel accepted (ticks held while the reader is away).
pub const MAX_CAPACITY: usize = 1 << 22;

#[derive(Debug, Clone, PartialEq)]
pub struct PeriodicConfig {
    pub period_ns: i64,
    pub overrun: Overrun,
    pub spin_ns: i64,
    /// Stop after that many ticks (None: until stopped).
    pub count: Option<u64>,
    /// Telemetry channel capacity, in ticks.
    pub capacity: usize,
    /// Request SCHED_FIFO at this priority (1..=99) when the thread starts.
    pub fifo_priority: Option<i32>,
}

/// The outcome of reading the telemetry channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Received {
    Tick(Tick),
    /// Nothing arrived in time; the loop is still running.
    Empty,
    /// The loop has ended and every tick it sent has been read.
    Finished,
}

#[derive(Debug)]
pub struct PeriodicThread {
    config: PeriodicConfig,
    stop: Arc<AtomicBool>,
    running: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    stats: Arc<TickStats>,
    rx: Mutex<Receiver<Tick>>,
    handle: Mutex<Option<JoinHandle<()>>>,
    /// None when no priority was requested; Some(Err(reason)) when the request was refused.
    realtime: Option<Result<(), String>>,
}

fn request_fifo(priority: i32) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: param is a valid sched_param; pthread_self() is the calling, live thread.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(rc).to_string())
    }
}

impl PeriodicThread {
    /// Starts the loop. `body` runs once per tick on the loop thread, after the tick is reported;
    /// returning false ends the loop.
    /// Returns once the thread runs (and its priority request has been answered).
    pub fn spawn(
        config: PeriodicConfig,
        mut body: impl FnMut(&Tick) -> bool + Send + 'static,
    ) -> CoreResult<Self> {
        if !(1..=MAX_CAPACITY).contains(&config.capacity) {
            return Err(CoreError::value(
                "capacity",
                format!(
                    "expected 1 to {MAX_CAPACITY} ticks, got {}",
                    config.capacity
                ),
            ));
        }
        if let Some(p) = config.fifo_priority
            && !(1..=99).contains(&p)
        {
            return Err(CoreError::value(
                "priority",
                format!("expected a SCHED_FIFO priority 1 to 99, got {p}"),
            ));
        }
        let mut clock = LoopClock::new(
            MonotonicClock,
            config.period_ns,
            config.overrun,
            config.spin_ns,
            config.count,
        );
        let stats = Arc::clone(clock.stats());
        let stop = Arc::new(AtomicBool::new(false));
        let running = Arc::new(AtomicBool::new(true));
        let dropped = Arc::new(AtomicU64::new(0));
        let (tx, rx) = mpsc::sync_channel::<Tick>(config.capacity);
        let (ready_tx, ready_rx) = mpsc::sync_channel(1);
        let priority = config.fifo_priority;
        let thread = {
            let (stop, running, dropped) = (stop.clone(), running.clone(), dropped.clone());
            std::thread::Builder::new()
                .name("microvis-periodic".into())
                .spawn(move || {
                    // Scheduling is set once at start, never on the tick path.
                    let _ = ready_tx.send(priority.map(request_fifo));
                    while !stop.load(Relaxed) && !clock.finished() {
                        let Some(tick) = clock.wait(MAX_SLICE_NS, || !stop.load(Relaxed)) else {
                            break;
                        };
                        if let Err(TrySendError::Full(_)) = tx.try_send(tick) {
                            dropped.fetch_add(1, Relaxed);
                        }
                        if !body(&tick) {
                            break;
                        }
                    }
                    running.store(false, Relaxed);
                })
                .map_err(|e| CoreError::value("PeriodicThread", format!("cannot start: {e}")))?
        };
        let realtime = ready_rx.recv().unwrap_or(None);
        Ok(PeriodicThread {
            config,
            stop,
            running,
            dropped,
            stats,
            rx: Mutex::new(rx),
            handle: Mutex::new(Some(thread)),
            realtime,
        })
    }

    pub fn config(&self) -> &PeriodicConfig {
        &self.config
    }
    pub fn stats(&self) -> &TickStats {
        &self.stats
    }
    /// Ticks that did not fit in the channel.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Relaxed)
    }
    pub fn is_running(&self) -> bool {
        self.running.load(Relaxed)
    }
    /// The SCHED_FIFO request: None if none was made, else whether it was granted.
    pub fn realtime(&self) -> Option<&Result<(), String>> {
        self.realtime.as_ref()
    }

    /// The next tick within `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Received {
        let rx = self
            .rx
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        match rx.recv_timeout(timeout) {
            Ok(tick) => Received::Tick(tick),
            Err(RecvTimeoutError::Timeout) => Received::Empty,
            Err(RecvTimeoutError::Disconnected) => Received::Finished,
        }
    }

    /// The next queued tick, without waiting.
    pub fn try_recv(&self) -> Received {
        let rx = self
            .rx
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        match rx.try_recv() {
            Ok(tick) => Received::Tick(tick),
            Err(TryRecvError::Empty) => Received::Empty,
            Err(TryRecvError::Disconnected) => Received::Finished,
        }
    }

    /// Ends the loop and joins its thread (within one wait slice, <= 50 ms, plus one body run).
    /// Ticks already queued stay readable.
    pub fn stop(&self) {
        self.stop.store(true, Relaxed);
        let handle = self
            .handle
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .take();
        if let Some(handle) = handle {
            // A panicking body has already ended the loop; there is nothing more to undo.
            let _ = handle.join();
        }
    }
}

impl Drop for PeriodicThread {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(period_ns: i64, count: Option<u64>, capacity: usize) -> PeriodicConfig {
        PeriodicConfig {
            period_ns,
            overrun: Overrun::Skip,
            spin_ns: 0,
            count,
            capacity,
            fifo_priority: None,
        }
    }

    #[test]
    fn runs_count_ticks_then_finishes() {
        let t = PeriodicThread::spawn(config(1_000_000, Some(20), 64), |_| true).unwrap();
        let mut indices = Vec::new();
        loop {
            match t.recv_timeout(Duration::from_secs(2)) {
                Received::Tick(tick) => indices.push(tick.index),
                Received::Finished => break,
                Received::Empty => panic!("loop stalled"),
            }
        }
        assert_eq!(indices.len(), 20);
        assert!(indices.windows(2).all(|w| w[1] > w[0]));
        assert!(!t.is_running());
        assert_eq!(t.stats().snapshot().ticks, 20);
        assert_eq!(t.dropped(), 0);
    }

    #[test]
    fn full_channel_drops_and_counts() {
        let t = PeriodicThread::spawn(config(100_000, Some(50), 8), |_| true).unwrap();
        while t.is_running() {
            std::thread::sleep(Duration::from_millis(2));
        }
        let mut queued = 0;
        while let Received::Tick(_) = t.try_recv() {
            queued += 1;
        }
        assert_eq!(queued, 8);
        assert_eq!(t.dropped(), 42);
        assert_eq!(t.try_recv(), Received::Finished);
    }

    #[test]
    fn stop_joins_a_long_period_loop_quickly() {
        let t = PeriodicThread::spawn(config(10_000_000_000, None, 4), |_| true).unwrap();
        std::thread::sleep(Duration::from_millis(20));
        let started = std::time::Instant::now();
        t.stop();
        assert!(started.elapsed() < Duration::from_millis(500));
        assert!(!t.is_running());
        assert!(matches!(t.try_recv(), Received::Tick(tick) if tick.index == 0));
    }

    #[test]
    fn body_can_end_the_loop() {
        let mut runs = 0;
        let body = move |_: &Tick| {
            runs += 1;
            runs < 5
        };
        let t = PeriodicThread::spawn(config(100_000, None, 16), body).unwrap();
        while t.is_running() {
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(t.stats().snapshot().ticks, 5);
        let mut reported = 0;
        while let Received::Tick(_) = t.try_recv() {
            reported += 1;
        }
        assert_eq!(
            reported, 5,
            "the last tick is reported before the body ends the loop"
        );
    }

    /// The loop thread's (policy, nice, slice), read on the thread itself.
    fn loop_thread_sched() -> (u32, i32, u64) {
        let (tx, rx) = mpsc::channel();
        let mut config = config(1_000_000, Some(1), 4);
        config.spin_ns = 200_000;
        let _t = PeriodicThread::spawn(config, move |_| {
            tx.send(super::super::ticker::thread_sched()).unwrap();
            true
        })
        .unwrap();
        rx.recv_timeout(Duration::from_secs(2)).unwrap()
    }

    #[test]
    fn loop_thread_asks_for_a_slice_of_its_spin_and_keeps_its_policy() {
        let (policy, nice, slice) = loop_thread_sched();
        assert_eq!(policy, libc::SCHED_OTHER as u32);
        // SAFETY: getpriority has no memory arguments; 0 is the calling thread's process.
        let our_nice = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        assert_eq!(nice, our_nice, "the nice value is inherited, not reset");
        // Linux >= 6.12 reports the requested slice (spin + 50 us); older kernels ignore it.
        assert!(slice == 250_000 || slice == 0, "slice {slice} ns");
    }

    #[test]
    fn refuses_bad_capacity_and_priority() {
        let err = PeriodicThread::spawn(config(1_000_000, None, 0), |_| true).unwrap_err();
        assert!(err.to_string().starts_with("capacity:"));
        let mut bad = config(1_000_000, None, 4);
        bad.fifo_priority = Some(0);
        let err = PeriodicThread::spawn(bad, |_| true).unwrap_err();
        assert!(err.to_string().starts_with("priority:"));
    }
}
