//! Tracking mode on 2448 x 2048 frames, and where its time goes: the edge probes along the
//! normals versus the robust geometric fit of the ellipse, and the side view's tracking pass;
//! and a full-frame ellipse fit on a 400 x 340 crop and on a camera frame.
//! Run: cargo bench -p microvis-core --bench tracking

use divan::Bencher;
use microvis_core::features::edges::{ProbeEdge, ProbeKernel, probe};
use microvis_core::features::ellipse::{Ellipse, FitOptions, fit_geometric};
use microvis_core::features::ellipse_track::{
    EllipseMeasurement, EllipseParams, EllipseTracker, fit_ellipse, narrow_kernel,
};
use microvis_core::features::side_view::{SideViewOptions, fit_side_view};
use microvis_core::image::ImageView;
use microvis_core::testing::{look, strip_frame};

fn main() {
    divan::main();
}

const WIDTH: usize = 2448;
const HEIGHT: usize = 2048;
const ELLIPSE: [f64; 5] = [1203.4, 1011.7, 180.0, 140.0, 0.5];

fn ellipse_frame() -> Vec<u8> {
    microvis_core::testing::ellipse_frame(WIDTH, HEIGHT, ELLIPSE, &look(200.0, 50.0, 0))
}

/// A dark horizontal-ish strip (the side view), flat ends.
fn side_frame() -> Vec<u8> {
    let look = look(50.0, 200.0, 7);
    strip_frame(WIDTH, HEIGHT, [1224.3, 1023.6], 0.012, 1500.0, 320.0, &look)
}

/// One tracking band's probes around the measured ellipse `m`, a site every px of arc (as the
/// tracker places them): `found` gets each site's eccentric anomaly and edge.
fn probe_band(
    img: &ImageView<'_, u8>,
    m: &EllipseMeasurement,
    kernel: &ProbeKernel,
    scratch: &mut Vec<f32>,
    mut found: impl FnMut(f64, ProbeEdge),
) {
    let e = m.fit.ellipse;
    let mut t = 0.0;
    while t < std::f64::consts::TAU {
        let (p, n) = e.point_normal(t);
        let edge = probe(
            img,
            kernel,
            p[0],
            p[1],
            n[0],
            n[1],
            m.outward_sign,
            5.0,
            scratch,
        );
        if let Some(edge) = edge {
            found(t, edge);
        }
        t += 1.0 / (e.a * t.sin()).hypot(e.b * t.cos());
    }
}

#[divan::bench]
fn ellipse_tracker_update(bencher: Bencher) {
    let data = ellipse_frame();
    let img = ImageView::contiguous(&data, WIDTH, HEIGHT).unwrap();
    let mut tracker = EllipseTracker::new(EllipseParams::default(), None, None).unwrap();
    tracker.update(&img).unwrap();
    bencher.bench_local(|| {
        tracker
            .update(divan::black_box(&img))
            .unwrap()
            .0
            .fit
            .ellipse
            .xc
    });
}

/// The probes of one tracking band alone.
#[divan::bench]
fn ellipse_band_probes(bencher: Bencher) {
    let data = ellipse_frame();
    let img = ImageView::contiguous(&data, WIDTH, HEIGHT).unwrap();
    let m = fit_ellipse(&img, None, &EllipseParams::default()).unwrap();
    let kernel = narrow_kernel(m.bias_variance, 4.0, m.face).unwrap(); // the tracker's
    let mut scratch = Vec::new();
    bencher.bench_local(|| {
        let mut found = 0usize;
        probe_band(divan::black_box(&img), &m, &kernel, &mut scratch, |_, _| {
            found += 1
        });
        found
    });
}

/// The robust geometric fit of one band's points, seeded by the previous ellipse.
#[divan::bench]
fn ellipse_band_fit(bencher: Bencher) {
    let data = ellipse_frame();
    let img = ImageView::contiguous(&data, WIDTH, HEIGHT).unwrap();
    let m = fit_ellipse(&img, None, &EllipseParams::default()).unwrap();
    let e: Ellipse = m.fit.ellipse;
    let (mut points, mut anomalies) = (Vec::new(), Vec::new());
    let kernel = narrow_kernel(m.bias_variance, 4.0, m.face).unwrap(); // the tracker's
    probe_band(&img, &m, &kernel, &mut Vec::new(), |t, edge| {
        points.push([edge.x, edge.y]);
        anomalies.push(t);
    });
    let options = FitOptions {
        bias_variance: m.bias_variance,
        robust: true,
        variance_inflation: 1.45,
    };
    bencher.bench_local(|| {
        fit_geometric(divan::black_box(&points), Some(&anomalies), &e, &options)
            .unwrap()
            .ellipse
            .xc
    });
}

#[divan::bench]
fn side_view_tracking(bencher: Bencher) {
    let data = side_frame();
    let img = ImageView::contiguous(&data, WIDTH, HEIGHT).unwrap();
    let options = SideViewOptions::default();
    let first = fit_side_view(&img, None, &options, None).unwrap();
    bencher.bench_local(|| {
        let sv = fit_side_view(divan::black_box(&img), None, &options, Some(&first)).unwrap();
        assert!(sv.tracked);
        sv.x0
    });
}

/// A full-frame fit (the search, the seeding pass, the face's finish and the narrow pass) of one
/// end face, 112 x 90 px, on a 400 x 340 crop and on a camera frame: the search's cost is most
/// of the difference (its decimated frame has ~32k blocks at either size).
#[divan::bench(args = [(400, 340), (WIDTH, HEIGHT)])]
fn ellipse_full_frame_fit(bencher: Bencher, (width, height): (usize, usize)) {
    let face = [
        0.5 * width as f64 + 1.3,
        0.5 * height as f64 - 0.6,
        112.0,
        90.0,
        1.9,
    ];
    let data = microvis_core::testing::ellipse_frame(width, height, face, &look(200.0, 50.0, 3));
    let img = ImageView::contiguous(&data, width, height).unwrap();
    let params = EllipseParams::default();
    bencher.bench_local(|| {
        fit_ellipse(divan::black_box(&img), None, &params)
            .unwrap()
            .fit
            .ellipse
            .xc
    });
}
