//! Rendered test frames shared by the integration tests: an end face and a side view pasted
//! into a frame of background.

use microvis_core::render::{
    Output, Pixels, TestImage, render_ellipse_image, render_polygon_image,
};

pub const BACKGROUND: u8 = 50;

/// A `width x height` frame of background with `patch` (rendered by `render`) pasted at
/// `(x0, y0)`: the target is rendered exactly in a patch, not over the whole frame.
pub fn frame(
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
pub fn end_face(width: usize, height: usize) -> Vec<u8> {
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
pub fn side_view(width: usize, height: usize) -> Vec<u8> {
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
