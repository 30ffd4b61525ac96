//! Tracking mode on 2448 x 2048 frames, and where its time goes: the edge probes along the
//! normals versus the robust geometric fit of the ellipse, and the side view's tracking pass.
//! Run: cargo bench -p microvis-core --bench tracking

use divan::Bencher;
use microvis_core::features::edges::{ProbeKernel, probe};
use microvis_core::features::ellipse::{Ellipse, FitOptions, fit_geometric};
use microvis_core::features::ellipse_track::{EllipseParams, EllipseTracker};
use microvis_core::features::side_view::{SideViewOptions, fit_side_view};
use microvis_core::image::ImageView;
use microvis_core::render::{
    Output, Pixels, TestImage, render_ellipse_image, render_polygon_image,
};

fn main() {
    divan::main();
}

const WIDTH: usize = 2448;
const HEIGHT: usize = 2048;
const ELLIPSE: [f64; 5] = [1203.4, 1011.7, 180.0, 140.0, 0.5];

fn options(seed: u64) -> TestImage {
    TestImage {
        inside: 200.0,
        outside: 50.0,
        blur_sigma: 1.5,
        noise_sigma: 2.0,
        gradient: [0.0, 0.0],
        seed,
        output: Output::Bits(8),
    }
}

fn bytes(pixels: Pixels) -> Vec<u8> {
    match pixels {
        Pixels::U8(p) => p,
        _ => unreachable!("8-bit output requested"),
    }
}

fn ellipse_frame() -> Vec<u8> {
    bytes(
        render_ellipse_image(WIDTH, HEIGHT, ELLIPSE, 0.0, &options(0))
            .unwrap()
            .pixels,
    )
}

/// A dark horizontal-ish strip (the side view), flat ends.
fn strip_frame() -> Vec<u8> {
    let (cx, cy, angle, len, wid) = (1224.3, 1023.6, 0.012f64, 1500.0, 320.0);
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
    let opts = TestImage {
        inside: 50.0,
        outside: 200.0,
        ..options(7)
    };
    bytes(
        render_polygon_image(WIDTH, HEIGHT, &polygon, &opts)
            .unwrap()
            .pixels,
    )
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

/// The probes of one tracking band alone (sites every px of arc, as the tracker places them).
#[divan::bench]
fn ellipse_band_probes(bencher: Bencher) {
    let data = ellipse_frame();
    let img = ImageView::contiguous(&data, WIDTH, HEIGHT).unwrap();
    let m =
        microvis_core::features::ellipse_track::fit_ellipse(&img, None, &EllipseParams::default())
            .unwrap();
    let e = m.fit.ellipse;
    let kernel = ProbeKernel::new(1.5, 4.0).unwrap();
    let mut scratch = Vec::new();
    bencher.bench_local(|| {
        let mut found = 0usize;
        let mut t = 0.0;
        while t < std::f64::consts::TAU {
            let (p, n) = e.point_normal(t);
            found += usize::from(
                probe(
                    &img,
                    &kernel,
                    p[0],
                    p[1],
                    n[0],
                    n[1],
                    m.outward_sign,
                    5.0,
                    &mut scratch,
                )
                .is_some(),
            );
            let speed = (e.a * t.sin()).hypot(e.b * t.cos());
            t += 1.0 / speed;
        }
        found
    });
}

/// The robust geometric fit of one band's points, seeded by the previous ellipse.
#[divan::bench]
fn ellipse_band_fit(bencher: Bencher) {
    let data = ellipse_frame();
    let img = ImageView::contiguous(&data, WIDTH, HEIGHT).unwrap();
    let m =
        microvis_core::features::ellipse_track::fit_ellipse(&img, None, &EllipseParams::default())
            .unwrap();
    let e: Ellipse = m.fit.ellipse;
    let kernel = ProbeKernel::new(1.5, 4.0).unwrap();
    let mut scratch = Vec::new();
    let (mut points, mut anomalies) = (Vec::new(), Vec::new());
    let mut t = 0.0;
    while t < std::f64::consts::TAU {
        let (p, n) = e.point_normal(t);
        if let Some(edge) = probe(
            &img,
            &kernel,
            p[0],
            p[1],
            n[0],
            n[1],
            m.outward_sign,
            5.0,
            &mut scratch,
        ) {
            points.push([edge.x, edge.y]);
            anomalies.push(t);
        }
        t += 1.0 / (e.a * t.sin()).hypot(e.b * t.cos());
    }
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
    let data = strip_frame();
    let img = ImageView::contiguous(&data, WIDTH, HEIGHT).unwrap();
    let options = SideViewOptions::default();
    let first = fit_side_view(&img, None, &options, None).unwrap();
    bencher.bench_local(|| {
        let sv = fit_side_view(divan::black_box(&img), None, &options, Some(&first)).unwrap();
        assert!(sv.tracked);
        sv.x0
    });
}
