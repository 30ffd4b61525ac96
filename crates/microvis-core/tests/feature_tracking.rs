//! `FeatureTracker::update_at`: a part moving steadily by several bands between frames stays
//! tracked, at the full-frame search's answer.

use microvis_core::features::vector::{AnyImage, FeatureOptions, FeatureTracker, measure_features};
use microvis_core::image::ImageView;
use microvis_core::testing::{ellipse_frame, look, strip_frame};

const W: usize = 640;
const H: usize = 480;
/// Per frame: 3x the 4 px band.
const STEP_PX: f64 = 12.0;

fn triple(k: usize) -> [Vec<u8>; 3] {
    let shift = STEP_PX * k as f64;
    let face = [200.0 + shift, 240.0, 90.0, 70.0, 0.4];
    let other = [210.0 + shift, 230.0 - 0.5 * shift, 80.0, 75.0, -0.3];
    [
        ellipse_frame(W, H, face, &look(200.0, 50.0, k as u64)),
        strip_frame(
            W,
            H,
            [320.0, 200.0 + shift],
            0.01,
            360.0,
            110.0,
            &look(50.0, 200.0, k as u64 + 7),
        ),
        ellipse_frame(W, H, other, &look(200.0, 50.0, k as u64 + 13)),
    ]
}

#[test]
fn a_steadily_moving_part_stays_tracked_where_the_full_frame_search_finds_it() {
    let options = FeatureOptions::default();
    let mut predicted = FeatureTracker::new(&options).unwrap();
    let mut plain = FeatureTracker::new(&options).unwrap();
    for k in 0..6 {
        let frames = triple(k);
        let views = frames
            .each_ref()
            .map(|f| AnyImage::U8(ImageView::contiguous(f, W, H).unwrap()));
        let images = [&views[0], &views[1], &views[2]];
        let at = predicted
            .update_at(images, 1_000_000_000 + k as i64 * 66_666_667)
            .unwrap();
        let without = plain.update(images).unwrap();
        let full = measure_features(images, &options, None).unwrap();
        if k >= 2 {
            // two results give the velocity: from the third frame on, the bands go where the part is
            assert_eq!(at.reacquired, [false; 3], "frame {k}");
            assert_eq!(
                without.reacquired, [true; 3],
                "frame {k}: the plain bands miss it"
            );
            for (a, b) in at.vector().iter().zip(full.vector()) {
                assert!(
                    (a - b).abs() < 0.01,
                    "frame {k}: {:?} vs {:?}",
                    at.vector(),
                    full.vector()
                );
            }
        }
    }
    // Frames out of time order give no velocity: the bands stay where the last result was.
    let frames = triple(6);
    let views = frames
        .each_ref()
        .map(|f| AnyImage::U8(ImageView::contiguous(f, W, H).unwrap()));
    let back = predicted
        .update_at([&views[0], &views[1], &views[2]], 0)
        .unwrap();
    assert_eq!(back.reacquired, [true; 3]);
}

/// The tracking bands' 4 px reach every edge of a part that moved up to 3 px (the re-centring
/// threshold, features::RECENTRE_FRACTION): one tracked pass is then as good as a full-frame
/// fit. Noise-free frames, so that only the band's placement could make the two differ.
#[test]
fn a_part_moved_up_to_three_px_is_tracked_as_the_full_frame_fit_finds_it() {
    use microvis_core::features::ellipse_track::{EllipseParams, EllipseTracker, fit_ellipse};
    let truth = [320.3, 240.6, 130.0, 100.0, 0.5];
    let mut still = look(200.0, 50.0, 0);
    still.noise_sigma = 0.0;
    let base = ellipse_frame(W, H, truth, &still);
    for (k, distance) in (0..8).flat_map(|k| [(k, 1.5), (k, 3.0)]) {
        let heading = std::f64::consts::TAU * k as f64 / 8.0;
        let mut moved = truth;
        moved[0] += distance * heading.cos();
        moved[1] += distance * heading.sin();
        let frame = ellipse_frame(W, H, moved, &still);
        let img = ImageView::contiguous(&frame, W, H).unwrap();
        let mut tracker = EllipseTracker::new(EllipseParams::default(), None, None).unwrap();
        tracker
            .update(&ImageView::contiguous(&base, W, H).unwrap())
            .unwrap();
        let (tracked, searched) = tracker.update(&img).unwrap();
        assert!(!searched, "heading {heading:.2}, {distance} px: lost");
        let full = fit_ellipse(&img, None, &EllipseParams::default()).unwrap();
        let (t, f) = (tracked.fit.ellipse, full.fit.ellipse);
        for (a, b) in [(t.xc, f.xc), (t.yc, f.yc), (t.a, f.a), (t.b, f.b)] {
            assert!(
                (a - b).abs() < 0.003,
                "heading {heading:.2}, {distance} px: {t:?} vs {f:?}"
            );
        }
    }
}
