//! Rendered test frames shared by the integration tests and the benches, not part of the API:
//! 8-bit renderings of an end face (an ellipse) and of a side view (a turned strip).

use crate::render::{
    Output, Pixels, Rendered, TestImage, render_ellipse_image, render_polygon_image,
};

/// The test frames' look: blur 1.5 px, seeded noise of 2 grey levels, 8 bits, no gradient.
pub fn look(inside: f64, outside: f64, seed: u64) -> TestImage {
    TestImage {
        inside,
        outside,
        blur_sigma: 1.5,
        noise_sigma: 2.0,
        gradient: [0.0, 0.0],
        seed,
        output: Output::Bits(8),
    }
}

/// A `width x height` frame of the ellipse `(xc, yc, a, b, theta)`.
pub fn ellipse_frame(width: usize, height: usize, ellipse: [f64; 5], look: &TestImage) -> Vec<u8> {
    bytes(render_ellipse_image(width, height, ellipse, 0.0, look).expect("a test ellipse renders"))
}

/// A `width x height` frame of a side view with flat ends: a `length x thickness` rectangle
/// centred on `centre`, its length turned by `angle` rad from +x.
pub fn strip_frame(
    width: usize,
    height: usize,
    centre: [f64; 2],
    angle: f64,
    length: f64,
    thickness: f64,
    look: &TestImage,
) -> Vec<u8> {
    let (u, n) = ([angle.cos(), angle.sin()], [-angle.sin(), angle.cos()]);
    let corner = |s: f64, t: f64| {
        [
            centre[0] + s * 0.5 * length * u[0] + t * 0.5 * thickness * n[0],
            centre[1] + s * 0.5 * length * u[1] + t * 0.5 * thickness * n[1],
        ]
    };
    let polygon = [
        corner(-1.0, -1.0),
        corner(1.0, -1.0),
        corner(1.0, 1.0),
        corner(-1.0, 1.0),
    ];
    bytes(render_polygon_image(width, height, &polygon, look).expect("a test strip renders"))
}

fn bytes(rendered: Rendered) -> Vec<u8> {
    match rendered.pixels {
        Pixels::U8(p) => p,
        _ => unreachable!("the test frames are 8-bit"),
    }
}
