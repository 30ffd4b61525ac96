//! Borrowed mono images: rows of pixels with a row stride, so that ROI slices of a larger frame
//! are read in place without copying.

use crate::error::{CoreError, CoreResult};

/// A pixel type the measurements accept (8- and 16-bit mono).
pub trait Pixel: Copy + Send + Sync + 'static + Into<u32> {
    /// The largest value the type can hold (a saturated pixel).
    const MAX: f32;
    fn to_f32(self) -> f32;
}

impl Pixel for u8 {
    const MAX: f32 = 255.0;
    #[inline]
    fn to_f32(self) -> f32 {
        f32::from(self)
    }
}

impl Pixel for u16 {
    const MAX: f32 = 65535.0;
    #[inline]
    fn to_f32(self) -> f32 {
        f32::from(self)
    }
}

/// A read-only image of `height` rows and `width` columns; row `r` starts at `r * row_stride`.
#[derive(Clone, Copy, Debug)]
pub struct ImageView<'a, T> {
    data: &'a [T],
    width: usize,
    height: usize,
    row_stride: usize,
}

impl<'a, T: Pixel> ImageView<'a, T> {
    /// Checks that `data` holds every pixel the geometry addresses.
    pub fn new(data: &'a [T], width: usize, height: usize, row_stride: usize) -> CoreResult<Self> {
        if width == 0 || height == 0 {
            return Err(CoreError::shape(
                "image",
                "a non-empty 2-D image",
                format!("{height}x{width}"),
            ));
        }
        if row_stride < width {
            return Err(CoreError::value(
                "image",
                format!("row stride {row_stride} < width {width}"),
            ));
        }
        let needed = (height - 1) * row_stride + width;
        if data.len() < needed {
            return Err(CoreError::value(
                "image",
                format!(
                    "buffer of {} pixels is too small for {height}x{width} (stride {row_stride})",
                    data.len()
                ),
            ));
        }
        Ok(Self {
            data,
            width,
            height,
            row_stride,
        })
    }

    /// A contiguous image (row stride = width).
    pub fn contiguous(data: &'a [T], width: usize, height: usize) -> CoreResult<Self> {
        Self::new(data, width, height, width)
    }

    #[inline]
    pub fn width(&self) -> usize {
        self.width
    }
    #[inline]
    pub fn height(&self) -> usize {
        self.height
    }
    #[inline]
    pub fn row_stride(&self) -> usize {
        self.row_stride
    }

    /// Row `r` as a slice of `width` pixels.
    #[inline]
    pub fn row(&self, r: usize) -> &'a [T] {
        let start = r * self.row_stride;
        &self.data[start..start + self.width]
    }

    /// The pixels at columns `c, c + 1` of rows `r, r + 1`: `[top-left, top-right, bottom-left,
    /// bottom-right]` (the four a bilinear interpolation reads). Needs `c + 1 < width` and
    /// `r + 1 < height`.
    #[inline(always)]
    pub fn quad(&self, c: usize, r: usize) -> [T; 4] {
        let start = r * self.row_stride + c;
        let rows = &self.data[start..start + self.row_stride + 2];
        [
            rows[0],
            rows[1],
            rows[self.row_stride],
            rows[self.row_stride + 1],
        ]
    }

    /// The bilinear interpolation between the pixels of [`Self::quad`]`(c, r)` at fractions
    /// `(fx, fy)` in [0, 1) of the way to the next column and row.
    #[inline(always)]
    pub fn interpolate(&self, c: usize, r: usize, fx: f32, fy: f32) -> f32
    where
        T: Pixel,
    {
        let [tl, tr, bl, br] = self.quad(c, r).map(Pixel::to_f32);
        let top = tl + fx * (tr - tl);
        let bottom = bl + fx * (br - bl);
        top + fy * (bottom - top)
    }

    /// Pixel at column `c`, row `r` (x = c, y = r).
    #[inline]
    pub fn get(&self, c: usize, r: usize) -> T {
        self.data[r * self.row_stride + c]
    }

    /// The sub-image `[r0, r0 + h) x [c0, c0 + w)`, without copying.
    pub fn sub_view(&self, c0: usize, r0: usize, w: usize, h: usize) -> CoreResult<Self> {
        if w == 0 || h == 0 || c0 + w > self.width || r0 + h > self.height {
            return Err(CoreError::value(
                "roi",
                format!(
                    "({c0}, {r0}, {w}, {h}) is empty or outside the {}x{} image",
                    self.width, self.height
                ),
            ));
        }
        let start = r0 * self.row_stride + c0;
        Ok(Self {
            data: &self.data[start..],
            width: w,
            height: h,
            row_stride: self.row_stride,
        })
    }
}

/// The view of `roi = [x0, y0, width, height]` (or the whole image) and its offset.
pub fn roi_view<'a, T: Pixel>(
    img: &ImageView<'a, T>,
    roi: Option<[usize; 4]>,
) -> CoreResult<(ImageView<'a, T>, f64, f64)> {
    match roi {
        None => Ok((*img, 0.0, 0.0)),
        Some([x0, y0, w, h]) => Ok((img.sub_view(x0, y0, w, h)?, x0 as f64, y0 as f64)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sub_view_reads_in_place() {
        let data: Vec<u8> = (0..20).collect();
        let img = ImageView::contiguous(&data, 5, 4).unwrap();
        let roi = img.sub_view(1, 2, 3, 2).unwrap();
        assert_eq!(roi.get(0, 0), 11);
        assert_eq!(roi.row(1), &[16, 17, 18]);
        assert!(img.sub_view(3, 0, 3, 1).is_err());
    }

    #[test]
    fn short_buffer_is_refused() {
        let data = [0u8; 9];
        assert!(ImageView::new(&data, 5, 2, 5).is_err());
        assert!(ImageView::new(&data, 0, 2, 5).is_err());
    }
}
