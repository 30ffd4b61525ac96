//! Tracking mode allocates nothing proportional to the frame (issue 3): a tracking step on a
//! 2448 x 2048 frame and on a half-size frame showing the same target allocates the same, and
//! once warm the trackers (end face, side view with its scratch, the serial 16-feature tracker)
//! allocate nothing at all.
//!
//! Its own test binary, so that it can count every allocation with a global allocator; one test
//! function, so that no other test allocates while it counts.

use microvis_core::features::ellipse_track::{EllipseParams, EllipseTracker};
use microvis_core::features::side_view::{
    SideViewOptions, SideViewScratch, fit_side_view, fit_side_view_reusing,
};
use microvis_core::features::vector::{AnyImage, FeatureOptions, FeatureTracker};
use microvis_core::image::ImageView;
use microvis_core::render::{
    Output, Pixels, TestImage, render_ellipse_image, render_polygon_image,
};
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

const BACKGROUND: u8 = 50;

/// A `width x height` frame of background with `patch` (rendered by `render`) pasted at
/// `(x0, y0)`: the target is rendered exactly in a patch, not over the whole frame.
fn frame(
    width: usize,
    height: usize,
    x0: usize,
    y0: usize,
    patch: (usize, usize, Vec<u8>),
) -> Vec<u8> {
    let (pw, ph, pixels) = patch;
    let mut data = vec![BACKGROUND; width * height];
    for r in 0..ph {
        data[(y0 + r) * width + x0..(y0 + r) * width + x0 + pw]
            .copy_from_slice(&pixels[r * pw..(r + 1) * pw]);
    }
    data
}

fn options(inside: f64) -> TestImage {
    TestImage {
        inside,
        outside: f64::from(BACKGROUND),
        blur_sigma: 1.5,
        noise_sigma: 2.0,
        gradient: [0.0, 0.0],
        seed: 3,
        output: Output::Bits(8),
    }
}

fn bytes(pixels: Pixels) -> Vec<u8> {
    match pixels {
        Pixels::U8(p) => p,
        _ => unreachable!("8-bit output requested"),
    }
}

/// An end face: a bright ellipse of semi-axes 180 x 150 px centred in the frame.
fn end_face(width: usize, height: usize) -> Vec<u8> {
    let size = 420;
    let ellipse = [210.3, 209.6, 180.0, 150.0, 0.4];
    let patch = render_ellipse_image(size, size, ellipse, 0.0, &options(200.0)).unwrap();
    frame(
        width,
        height,
        (width - size) / 2,
        (height - size) / 2,
        (size, size, bytes(patch.pixels)),
    )
}

/// A side view: a dark strip of 900 x 200 px (slightly turned) centred in the frame.
fn side_view(width: usize, height: usize) -> Vec<u8> {
    let (pw, ph) = (1000, 300);
    let (cx, cy, angle, len, wid) = (500.2, 150.4, 0.01f64, 900.0, 200.0);
    let (u, n) = ([angle.cos(), angle.sin()], [-angle.sin(), angle.cos()]);
    let corner = |s: f64, t: f64| {
        [
            cx + s * 0.5 * len * u[0] + t * 0.5 * wid * n[0],
            cy + s * 0.5 * len * u[1] + t * 0.5 * wid * n[1],
        ]
    };
    let polygon = [
        corner(-1.0, -1.0),
        corner(1.0, -1.0),
        corner(1.0, 1.0),
        corner(-1.0, 1.0),
    ];
    let patch = render_polygon_image(pw, ph, &polygon, &options(10.0)).unwrap();
    frame(
        width,
        height,
        (width - pw) / 2,
        (height - ph) / 2,
        (pw, ph, bytes(patch.pixels)),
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
}
