//! Tracking mode allocates nothing proportional to the frame (issue 3): a tracking step on a
//! 2448 x 2048 frame and on a half-size frame showing the same target allocates the same, and
//! once warm the trackers (end face, side view with its scratch, the serial 16-feature tracker)
//! allocate nothing at all.
//!
//! Its own test binary, so that it can count every allocation with a global allocator; one test
//! function, so that no other test allocates while it counts.

use microvis_core::control::AdaptiveGain;
use microvis_core::control::continuous::{
    Compensation, ContinuousConfig, ContinuousServo, Next, Status,
};
use microvis_core::features::ellipse_track::{EllipseParams, EllipseTracker};
use microvis_core::features::side_view::{
    SideViewOptions, SideViewScratch, fit_side_view, fit_side_view_reusing,
};
use microvis_core::features::vector::{AnyImage, FeatureOptions, FeatureTracker};
use microvis_core::image::ImageView;
use microvis_core::motion::MotionParams;
use std::time::Duration;
mod common;

use common::{end_face, side_view};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

/// The system allocator, counting the calls and bytes requested (reallocations count their new
/// size: what a growing buffer costs).
struct Counting;

static CALLS: AtomicUsize = AtomicUsize::new(0);
static BYTES: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        CALLS.fetch_add(1, Relaxed);
        BYTES.fetch_add(layout.size(), Relaxed);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        CALLS.fetch_add(1, Relaxed);
        BYTES.fetch_add(new_size, Relaxed);
        // SAFETY: `ptr` came from `System` with this layout.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Calls and bytes allocated while `f` runs.
fn allocations<R>(f: impl FnOnce() -> R) -> (usize, usize, R) {
    let (calls, bytes) = (CALLS.load(Relaxed), BYTES.load(Relaxed));
    let result = f();
    (
        CALLS.load(Relaxed) - calls,
        BYTES.load(Relaxed) - bytes,
        result,
    )
}

/// Bytes and calls of one warm tracking step of each tracker on `width x height` frames.
#[derive(Debug, PartialEq)]
struct Step {
    ellipse: (usize, usize),
    side: (usize, usize),
    side_one_shot: (usize, usize),
    features_serial: (usize, usize),
    features_parallel: (usize, usize),
}

fn tracking_steps(width: usize, height: usize) -> Step {
    let (face, side) = (end_face(width, height), side_view(width, height));
    let face_view = ImageView::contiguous(&face, width, height).unwrap();
    let side_view = ImageView::contiguous(&side, width, height).unwrap();

    let mut tracker = EllipseTracker::new(EllipseParams::default(), None, None).unwrap();
    assert!(
        tracker.update(&face_view).unwrap().1,
        "first update searches"
    );
    assert!(
        !tracker.update(&face_view).unwrap().1,
        "second update tracks"
    );
    let (calls, bytes, (_, full)) = allocations(|| tracker.update(&face_view).unwrap());
    assert!(!full);
    let ellipse = (calls, bytes);

    let options = SideViewOptions::default();
    let first = fit_side_view(&side_view, None, &options, None).unwrap();
    let mut scratch = SideViewScratch::default();
    let mut track =
        || fit_side_view_reusing(&side_view, None, &options, Some(&first), &mut scratch).unwrap();
    assert!(track().tracked);
    let (calls, bytes, tracked) = allocations(&mut track);
    assert!(tracked.tracked);
    let side = (calls, bytes);
    let (calls, bytes, tracked) =
        allocations(|| fit_side_view(&side_view, None, &options, Some(&first)).unwrap());
    assert!(tracked.tracked);
    let side_one_shot = (calls, bytes);

    let images = [
        AnyImage::U8(face_view),
        AnyImage::U8(side_view),
        AnyImage::U8(face_view),
    ];
    let features = |parallel: bool| {
        let mut tracker = FeatureTracker::new(&FeatureOptions {
            parallel,
            ..FeatureOptions::default()
        })
        .unwrap();
        tracker
            .update([&images[0], &images[1], &images[2]])
            .unwrap();
        tracker
            .update([&images[0], &images[1], &images[2]])
            .unwrap();
        let (calls, bytes, f) = allocations(|| {
            tracker
                .update([&images[0], &images[1], &images[2]])
                .unwrap()
        });
        assert_eq!(f.reacquired, [false; 3]);
        (calls, bytes)
    };
    Step {
        ellipse,
        side,
        side_one_shot,
        features_serial: features(false),
        features_parallel: features(true),
    }
}

/// Calls and bytes of `ticks` warm ticks of the continuous servo engine (its loop thread and the
/// pushing and reading thread together), one new triple per tick.
fn continuous_ticks(width: usize, height: usize, ticks: usize) -> (usize, usize) {
    let (face, side) = (end_face(width, height), side_view(width, height));
    let face = AnyImage::U8(ImageView::contiguous(&face, width, height).unwrap());
    let side = AnyImage::U8(ImageView::contiguous(&side, width, height).unwrap());
    let mut control = vec![0.0; 16];
    control[0] = 1e-3;
    let servo = ContinuousServo::start(ContinuousConfig {
        period_ns: 5_000_000,
        spin_ns: 100_000,
        fifo_priority: None,
        features: FeatureOptions::default(),
        dof: 1,
        control,
        goal: [0.0; 16],
        kp: vec![0.1],
        ki: vec![0.5],
        limit: vec![1.0],
        start_target: vec![0.0],
        compensation: Compensation::Profile {
            params: MotionParams {
                acceleration_mm_s2: 20.0,
                jerk_mm_s3: 5000.0,
                servo_overshoot: 0.05,
                servo_settling_time_s: 0.03,
                path_scale: [1.0; 6],
            },
            axes: vec![0],
            velocity: 1.0,
            delay_ns: 0,
        },
        watchdog_periods: 1_000,
        capacity: 64,
        adaptive_gain: Some(AdaptiveGain::new(2.0, 0.5, 10.0).unwrap()),
        hold_band: Some(vec![1e-9; 1]),
    })
    .unwrap();
    let tick = |exposure_ns: i64| {
        servo.mailbox().push([&face, &side, &face], exposure_ns);
        loop {
            match servo.recv_timeout(Duration::from_secs(10)) {
                Next::Decision(d) if d.status == Status::NoFrame => continue,
                Next::Decision(d) => return d.status,
                other => panic!("engine stopped: {other:?} {:?}", servo.failure()),
            }
        }
    };
    for k in 0..4 {
        assert_eq!(tick(1 + k), Status::Command);
    }
    let (calls, bytes, ()) = allocations(|| {
        for k in 0..ticks {
            assert_eq!(tick(10 + k as i64), Status::Command);
        }
    });
    servo.stop();
    (calls, bytes)
}

#[test]
fn tracking_allocates_nothing_proportional_to_the_frame() {
    let (width, height) = (2448, 2048);
    let full = tracking_steps(width, height);
    let half = tracking_steps(width / 2, height / 2);
    println!("2448x2048: {full:?}\n1224x1024: {half:?} (calls, bytes)");
    // Once warm, the trackers reuse their buffers: no allocation at all.
    for step in [&full, &half] {
        assert_eq!(step.ellipse, (0, 0), "end face");
        assert_eq!(step.side, (0, 0), "side view");
        assert_eq!(step.features_serial, (0, 0), "16 features");
    }
    // What remains depends on the target, not the frame: the one-shot side view's buffers
    // (bounded by its site counts) and the two threads of the parallel 16-feature step.
    let frame_bytes = width * height;
    assert_eq!(full.side_one_shot, half.side_one_shot);
    assert!(full.side_one_shot.1 < frame_bytes / 50, "{full:?}");
    assert_eq!(full.features_parallel, half.features_parallel);
    assert!(full.features_parallel.1 < 4096, "{full:?}");
    // The continuous servo's tick (mailbox swap, 16 features, error, compensation, PI, channel)
    // and the frame pushes allocate nothing once warm.
    assert_eq!(
        continuous_ticks(width / 2, height / 2, 10),
        (0, 0),
        "continuous ticks"
    );
}
