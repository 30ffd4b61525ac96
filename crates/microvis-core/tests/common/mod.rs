//! The integration tests' frames: an end face and a side view, each rendered in a patch pasted
//! into the middle of a frame of background (not over the whole frame: that is slow).

use microvis_core::testing::{ellipse_frame, look, strip_frame};

const BACKGROUND: u8 = 50;

/// A `width x height` frame of background with the `patch_width x patch_height` `patch` pasted
/// in its middle.
fn centred(width: usize, height: usize, patch_width: usize, patch: Vec<u8>) -> Vec<u8> {
    let patch_height = patch.len() / patch_width;
    let (x0, y0) = ((width - patch_width) / 2, (height - patch_height) / 2);
    let mut data = vec![BACKGROUND; width * height];
    for (r, row) in patch.chunks_exact(patch_width).enumerate() {
        let start = (y0 + r) * width + x0;
        data[start..start + patch_width].copy_from_slice(row);
    }
    data
}

/// An end face: a bright ellipse of semi-axes 180 x 150 px centred in the frame.
pub fn end_face(width: usize, height: usize) -> Vec<u8> {
    let face = [210.3, 209.6, 180.0, 150.0, 0.4];
    let patch = ellipse_frame(420, 420, face, &look(200.0, f64::from(BACKGROUND), 3));
    centred(width, height, 420, patch)
}

/// A side view: a dark strip of 900 x 200 px (slightly turned) centred in the frame.
pub fn side_view(width: usize, height: usize) -> Vec<u8> {
    let look = look(10.0, f64::from(BACKGROUND), 3);
    let patch = strip_frame(1000, 300, [500.2, 150.4], 0.01, 900.0, 200.0, &look);
    centred(width, height, 1000, patch)
}
