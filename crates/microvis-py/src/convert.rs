//! Conversion of Python arguments into core types, in one place, with errors that name the
//! argument: float64 matrices and vectors, borrowed uint8/uint16 images (read in place when rows
//! are unit-strided), the extractors parsed once at the boundary (as polars' `Wrap<T>`):
//! [`Real`], [`Roi`], `Wrap<Polarity>`, `Wrap<FocusMethod>`, the `**options` of the feature
//! and render functions ([`Keywords`]) and the render arguments they share; and the
//! other way, [`NdArray`]: a result's array field as Python reads it.

use crate::errors::{Error, Result};
use microvis_core::CoreResult;
use microvis_core::features::ellipse_track::EllipseParams;
use microvis_core::features::focus::FocusMethod;
use microvis_core::features::locate::Polarity;
use microvis_core::features::side_view::SideViewOptions;
use microvis_core::features::vector::FeatureOptions;
use microvis_core::image::{ImageView, Pixel};
use microvis_core::render::realistic::{Effects, render_realistic};
use microvis_core::render::{self, Finish, Output, Rendered, Shape, TestImage};
use nalgebra::DMatrix;
use numpy::ndarray::Dimension;
use numpy::{
    Element, IntoPyArray, PyArray, PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray1,
    PyReadonlyArray2, PyUntypedArray, PyUntypedArrayMethods, ToPyArray,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict};

/// A Python argument parsed once into a core type (polars' `Wrap<T>`): the orphan rule keeps
/// `FromPyObject` off the core's own types.
#[derive(Clone, Copy, Debug)]
pub struct Wrap<T>(pub T);

/// `polarity`: None (either), "dark" or "bright".
impl<'a, 'py> FromPyObject<'a, 'py> for Wrap<Polarity> {
    type Error = PyErr;

    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        let name: Option<String> = obj.extract()?;
        Ok(Wrap(Polarity::parse(name.as_deref()).map_err(Error::from)?))
    }
}

impl Wrap<Polarity> {
    /// The polarity of an optional argument (None: either).
    pub fn or_any(polarity: Option<Self>) -> Polarity {
        polarity.map_or(Polarity::Any, |p| p.0)
    }
}

/// `method`: one of `FOCUS_METHODS`.
impl<'a, 'py> FromPyObject<'a, 'py> for Wrap<FocusMethod> {
    type Error = PyErr;

    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        let name: std::borrow::Cow<'_, str> = obj.extract()?;
        Ok(Wrap(FocusMethod::parse(&name).map_err(Error::from)?))
    }
}

/// A `roi` argument `(x, y, width, height)` in pixels: columns `[x, x + width)`, rows
/// `[y, y + height)`, as the core's `[x, y, width, height]`.
#[derive(Clone, Copy, Debug)]
pub struct Roi(pub [usize; 4]);

impl<'a, 'py> FromPyObject<'a, 'py> for Roi {
    type Error = PyErr;

    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        let (x, y, width, height): (i64, i64, i64, i64) = obj.extract()?;
        if x < 0 || y < 0 || width <= 0 || height <= 0 {
            return Err(PyValueError::new_err(format!(
                "roi: expected (x, y, width, height) with x, y >= 0 and a positive size, got \
                 ({x}, {y}, {width}, {height})"
            )));
        }
        Ok(Roi([x, y, width, height].map(|v| v as usize)))
    }
}

impl Roi {
    /// The core's form of an optional `roi`.
    pub fn bounds(roi: Option<Roi>) -> Option<[usize; 4]> {
        roi.map(|r| r.0)
    }
}

/// The `**options` of `function`, taken keyword by keyword as PyO3 takes declared ones: a value
/// of the wrong type is a TypeError naming its keyword, and [`Keywords::finish`] refuses what no
/// one took, as Python refuses an unexpected keyword.
pub struct Keywords<'py> {
    function: &'static str,
    given: Vec<(String, Bound<'py, PyAny>)>,
}

impl<'py> Keywords<'py> {
    pub fn new(function: &'static str, options: Option<&Bound<'py, PyDict>>) -> PyResult<Self> {
        let given = options
            .into_iter()
            .flat_map(|d| d.iter())
            .map(|(key, value)| Ok((key.extract::<String>()?, value)))
            .collect::<PyResult<_>>()?;
        Ok(Self { function, given })
    }

    /// The value of keyword `name`, or `default` when it was not given.
    pub fn take<T: for<'a> FromPyObject<'a, 'py>>(
        &mut self,
        name: &str,
        default: T,
    ) -> PyResult<T> {
        match self.given.iter().position(|(key, _)| key == name) {
            None => Ok(default),
            Some(i) => keyword(name, &self.given.remove(i).1),
        }
    }

    /// A TypeError for a keyword that no [`Keywords::take`] asked for.
    pub fn finish(self) -> PyResult<()> {
        match self.given.first() {
            None => Ok(()),
            Some((key, _)) => Err(PyTypeError::new_err(format!(
                "{}() got an unexpected keyword argument '{key}'",
                self.function
            ))),
        }
    }
}

/// The keyword arguments shared by `measure_features` and `FeatureTracker`, parsed once into
/// the core's [`FeatureOptions`]: `roi1..3`, `polarity1..3` (views 1, 2, 3), `blur_sigma`,
/// `range_px` (both tracking bands) and `parallel`.
pub struct FeatureArgs;

impl FeatureArgs {
    /// Parses `options` (the `**options` of `function`).
    pub fn parse(
        function: &'static str,
        options: Option<&Bound<'_, PyDict>>,
    ) -> Result<FeatureOptions> {
        let mut kw = Keywords::new(function, options)?;
        let mut rois = [None; 3];
        let mut polarities = [Polarity::Any; 3];
        for (i, (roi, polarity)) in rois.iter_mut().zip(&mut polarities).enumerate() {
            *roi = Roi::bounds(kw.take(&format!("roi{}", i + 1), None)?);
            *polarity = Wrap::or_any(kw.take(&format!("polarity{}", i + 1), None)?);
        }
        let blur_sigma = kw.take("blur_sigma", None)?;
        let range_px = kw.take("range_px", Real(4.0))?.0;
        let parallel = kw.take("parallel", true)?;
        kw.finish()?;
        let ellipse = |polarity| {
            let params = EllipseParams {
                polarity,
                blur_sigma,
                ..EllipseParams::default()
            };
            params.validate().map(|()| params)
        };
        Ok(FeatureOptions {
            ellipse: [ellipse(polarities[0])?, ellipse(polarities[2])?],
            side: SideViewOptions {
                polarity: polarities[1],
                blur_sigma,
                range_px,
            },
            rois,
            ellipse_range_px: range_px,
            parallel,
        })
    }
}

/// A keyword's value, a TypeError naming the keyword as PyO3 names a declared one.
fn keyword<'py, T: for<'a> FromPyObject<'a, 'py>>(
    name: &str,
    value: &Bound<'py, PyAny>,
) -> PyResult<T> {
    value.extract::<T>().map_err(|err| {
        let err: PyErr = err.into();
        if err.is_instance_of::<PyTypeError>(value.py()) {
            PyTypeError::new_err(format!("argument '{name}': {}", err.value(value.py())))
        } else {
            err
        }
    })
}

/// The arguments `render_shapes` and `render_realistic` share: the frame, the `(value, ellipse
/// or vertices)` shapes painted in order over `background`, and the keywords `blur_sigma`,
/// `noise_sigma` (read noise), `shot_gain` (all 0 by default) and those of [`take_output`].
pub struct ShapesArgs {
    pub width: usize,
    pub height: usize,
    pub background: f64,
    pub shapes: Vec<(f64, Shape)>,
    pub blur_sigma: f64,
    pub finish: Finish,
}

impl ShapesArgs {
    pub fn take(
        width: i64,
        height: i64,
        shapes: &Bound<'_, PyAny>,
        background: f64,
        kw: &mut Keywords<'_>,
    ) -> Result<Self> {
        let (width, height) = (side("width", width)?, side("height", height)?);
        let shapes = shapes
            .try_iter()
            .map_err(|_| PyTypeError::new_err("shapes: expected a sequence of (value, geometry)"))?
            .map(|item| shape_arg(&item?))
            .collect::<Result<_>>()?;
        let blur_sigma = kw.take("blur_sigma", 0.0)?;
        let read_noise = kw.take("noise_sigma", 0.0)?;
        let shot_gain = kw.take("shot_gain", 0.0)?;
        let (gradient, seed, output) = take_output(kw)?;
        Ok(Self {
            width,
            height,
            background,
            shapes,
            blur_sigma,
            finish: Finish {
                gradient,
                read_noise,
                shot_gain,
                output,
                seed,
            },
        })
    }

    /// Renders the scene: plain (`render_shapes`), or with a real microscope's `effects`
    /// (`render_realistic`).
    pub fn render(&self, effects: Option<&Effects>) -> CoreResult<Rendered> {
        let (w, h, bg, shapes) = (self.width, self.height, self.background, &self.shapes);
        match effects {
            None => render::render_shapes(w, h, bg, shapes, self.blur_sigma, &self.finish),
            Some(e) => render_realistic(w, h, bg, shapes, self.blur_sigma, &self.finish, e),
        }
    }
}

/// The keywords of `render_ellipse_image` and `render_polygon_image`: `inside` (200),
/// `outside` (50), `blur_sigma` (1.5), `noise_sigma` (0) and those of [`take_output`].
pub fn take_test_image(kw: &mut Keywords<'_>) -> Result<TestImage> {
    let inside = kw.take("inside", 200.0)?;
    let outside = kw.take("outside", 50.0)?;
    let blur_sigma = kw.take("blur_sigma", 1.5)?;
    let noise_sigma = kw.take("noise_sigma", 0.0)?;
    let (gradient, seed, output) = take_output(kw)?;
    Ok(TestImage {
        inside,
        outside,
        blur_sigma,
        noise_sigma,
        gradient,
        seed,
        output,
    })
}

/// The keywords every renderer takes: `gradient` `(gx, gy)` (None: flat), `seed` (0) and the
/// output, `bits` 8, 12 or 16 (8) unless `float_output` (False).
fn take_output(kw: &mut Keywords<'_>) -> Result<([f64; 2], u64, Output)> {
    let gradient = match kw.take::<Option<Bound<'_, PyAny>>>("gradient", None)? {
        Some(g) => fixed_vector::<2>("gradient", &g)?,
        None => [0.0, 0.0],
    };
    let seed = kw.take("seed", 0)?;
    let bits = kw.take("bits", 8)?;
    let output = if kw.take("float_output", false)? {
        Output::Float
    } else {
        Output::from_bits(bits)?
    };
    Ok((gradient, seed, output))
}

/// A frame side `what` in pixels, 1 to the renderer's largest.
pub fn side(what: &str, v: i64) -> PyResult<usize> {
    usize::try_from(v)
        .ok()
        .filter(|&s| s > 0 && s <= render::MAX_SIDE)
        .ok_or_else(|| {
            PyValueError::new_err(format!(
                "{what}: expected 1..={} pixels, got {v}",
                render::MAX_SIDE
            ))
        })
}

/// Exactly `N` real numbers.
pub fn fixed_vector<const N: usize>(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<[f64; N]> {
    let v = vector_f64(what, obj)?;
    <[f64; N]>::try_from(v.as_slice()).map_err(|_| {
        PyValueError::new_err(format!("{what}: expected {N} numbers, got {}", v.len()))
    })
}

/// `(xc, yc, a, b, theta)` from a 5-sequence or from an object with those attributes.
pub fn ellipse_arg(obj: &Bound<'_, PyAny>) -> Result<[f64; 5]> {
    let names = ["xc", "yc", "a", "b", "theta"];
    if names.iter().all(|n| obj.hasattr(*n).unwrap_or(false)) {
        let mut out = [0.0; 5];
        for (o, n) in out.iter_mut().zip(names) {
            *o = obj.getattr(n)?.extract()?;
        }
        return Ok(out);
    }
    Ok(fixed_vector::<5>("ellipse", obj)?)
}

/// One `(value, geometry)` entry of `shapes`: a 5-sequence is an ellipse, an n x 2 array a polygon.
fn shape_arg(item: &Bound<'_, PyAny>) -> Result<(f64, Shape)> {
    let (value, geometry): (f64, Bound<'_, PyAny>) = item.extract().map_err(|_| {
        PyTypeError::new_err("shapes: expected a sequence of (value, ellipse or vertices) pairs")
    })?;
    let ndim: usize = item
        .py()
        .import("numpy")?
        .call_method1("ndim", (&geometry,))?
        .extract()?;
    Ok(if ndim == 2 {
        (value, Shape::Polygon(points_xy("shapes", &geometry)?))
    } else {
        (value, Shape::Ellipse(ellipse_arg(&geometry)?))
    })
}

/// The `(x, y)` rows of an n x 2 array-like of points.
pub fn points_xy(what: &str, points: &Bound<'_, PyAny>) -> Result<Vec<[f64; 2]>> {
    let m = matrix_f64(what, points)?;
    if m.ncols() != 2 {
        return Err(microvis_core::CoreError::shape(
            what,
            "an n x 2 array of (x, y)",
            format!("({}, {})", m.nrows(), m.ncols()),
        )
        .into());
    }
    Ok(m.row_iter().map(|r| [r[0], r[1]]).collect())
}

/// A real-number argument that refuses `bool` (Python would pass `True` as 1.0: `Ticker(True)`
/// is a mistake, not a 1 s period). PyO3 prefixes the argument's name to the error.
#[derive(Clone, Copy, Debug)]
pub struct Real(pub f64);

impl<'a, 'py> FromPyObject<'a, 'py> for Real {
    type Error = PyErr;

    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        if obj.is_instance_of::<PyBool>() {
            return Err(PyTypeError::new_err("expected a real number, got bool"));
        }
        Ok(Real(obj.extract::<f64>()?))
    }
}

/// `out` as a writable float64 vector of `len` elements, or an error saying what was expected
/// and what came (rust-numpy's own message names neither dtype nor shape).
pub fn out_vector<'py>(
    obj: &Bound<'py, PyAny>,
    len: usize,
) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
    let expected = format!("an aligned, contiguous float64 array of shape ({len},)");
    let Ok(array) = obj.cast::<PyUntypedArray>() else {
        let got = obj.get_type().name().map_or("?".into(), |n| n.to_string());
        return Err(PyTypeError::new_err(format!(
            "out: expected {expected}, got {got}"
        )));
    };
    let dtype = array.dtype().str().map_or("?".into(), |s| s.to_string());
    let Ok(typed) = array.cast::<numpy::PyArray1<f64>>() else {
        return Err(PyTypeError::new_err(format!(
            "out: expected {expected}, got dtype {dtype} with shape {}",
            shape_text(array.shape())
        )));
    };
    let layout = if !in_place_readable(typed) {
        ", unaligned"
    } else if !typed.is_contiguous() {
        ", not contiguous"
    } else if typed.len() == len {
        return Ok(typed.clone());
    } else {
        ""
    };
    Err(PyValueError::new_err(format!(
        "out: expected {expected}, got shape {}{layout}",
        shape_text(array.shape())
    )))
}

/// A shape as Python writes it: `(3,)`, `(2, 3)`.
fn shape_text(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// A float64 matrix from any 2-D array-like of real numbers; NaN and infinity are refused.
pub fn matrix_f64(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<DMatrix<f64>> {
    // Fast path: a float64 ndarray is read in place (any strides in whole elements).
    let m = if let Ok(view) = obj.extract::<PyReadonlyArray2<'_, f64>>()
        && in_place_readable(&view)
    {
        let a = view.as_array();
        DMatrix::from_fn(a.nrows(), a.ncols(), |i, j| a[[i, j]])
    } else {
        let view: PyReadonlyArray2<'_, f64> = real_array(what, obj, 2)?.extract()?;
        let a = view.as_array();
        DMatrix::from_fn(a.nrows(), a.ncols(), |i, j| a[[i, j]])
    };
    ensure_finite(what, m.as_slice())?;
    Ok(m)
}

/// A float64 vector from any 1-D array-like of real numbers; NaN and infinity are refused.
pub fn vector_f64(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    let values: Vec<f64> = if let Ok(view) = obj.extract::<PyReadonlyArray1<'_, f64>>()
        && in_place_readable(&view)
    {
        view.as_array().iter().copied().collect()
    } else {
        let view: PyReadonlyArray1<'_, f64> = real_array(what, obj, 1)?.extract()?;
        view.as_array().iter().copied().collect()
    };
    ensure_finite(what, &values)?;
    Ok(values)
}

/// Whether `array` can be read in place: an aligned data pointer and strides in whole elements.
/// numpy allows neither to hold (a field of a packed structured array, a buffer at a byte offset);
/// rust-numpy's views divide the byte strides by the item size, so they would read such an array at
/// the wrong addresses. Anything else is read from a copy.
pub fn in_place_readable<T: Element, D: Dimension>(array: &Bound<'_, PyArray<T, D>>) -> bool {
    let size = std::mem::size_of::<T>() as isize;
    (array.data() as usize).is_multiple_of(std::mem::align_of::<T>())
        && array.strides().iter().all(|stride| stride % size == 0)
}

/// `obj` as a float64 numpy array of `ndim` dimensions: TypeError for what is not a real numeric
/// array (strings, objects, complex), ValueError for another dimensionality.
fn real_array<'py>(
    what: &str,
    obj: &Bound<'py, PyAny>,
    ndim: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let np = obj.py().import("numpy")?;
    let arr = np.call_method1("asarray", (obj,)).map_err(|e| {
        PyTypeError::new_err(format!(
            "{what}: expected a {ndim}-D array of numbers ({e})"
        ))
    })?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "f" | "i" | "u" | "b") {
        let dtype = arr.getattr("dtype")?.str()?.to_string();
        return Err(PyTypeError::new_err(format!(
            "{what}: expected a real numeric array, got dtype {dtype}"
        )));
    }
    let got: usize = arr.getattr("ndim")?.extract()?;
    if got != ndim {
        let shape = arr.getattr("shape")?.str()?.to_string();
        return Err(PyValueError::new_err(format!(
            "{what}: expected a {ndim}-D array, got shape {shape}"
        )));
    }
    arr.call_method1("astype", ("float64",))
}

fn ensure_finite(what: &str, values: &[f64]) -> Result<()> {
    Ok(microvis_core::error::ensure_finite(what, values)?)
}

/// A result class's float64 array field (`[f64; N]` or `[[f64; C]; R]`): Python reads it as a
/// fresh numpy array, a copy of its own to write to, and the result stays as it was computed.
#[derive(Clone, Copy, Debug)]
pub struct NdArray<A>(pub A);

impl<'py, const N: usize> IntoPyObject<'py> for &NdArray<[f64; N]> {
    type Target = numpy::PyArray1<f64>;
    type Output = Bound<'py, Self::Target>;
    type Error = std::convert::Infallible;

    fn into_pyobject(self, py: Python<'py>) -> std::result::Result<Self::Output, Self::Error> {
        Ok(numpy::PyArray1::from_slice(py, &self.0))
    }
}

impl<'py, const R: usize, const C: usize> IntoPyObject<'py> for &NdArray<[[f64; C]; R]> {
    type Target = PyArray2<f64>;
    type Output = Bound<'py, Self::Target>;
    type Error = std::convert::Infallible;

    fn into_pyobject(self, py: Python<'py>) -> std::result::Result<Self::Output, Self::Error> {
        Ok(numpy::ndarray::arr2(&self.0).into_pyarray(py))
    }
}

/// A numpy array (row-major) holding a copy of `m`.
pub fn matrix_to_numpy<'py>(py: Python<'py>, m: &DMatrix<f64>) -> Bound<'py, PyArray2<f64>> {
    m.to_pyarray(py)
}

/// A borrowed 2-D uint8 or uint16 image argument.
pub enum ImageArg<'py> {
    U8(PyReadonlyArray2<'py, u8>),
    U16(PyReadonlyArray2<'py, u16>),
}

/// A view of an [`ImageArg`] the core can read (Send, so it crosses `py.detach`).
pub use microvis_core::features::vector::AnyImage as AnyView;

/// Pixel storage for a view: in place when rows are unit-strided, else a contiguous copy.
pub enum Pixels<'a> {
    U8(ViewData<'a, u8>),
    U16(ViewData<'a, u16>),
}

pub struct ViewData<'a, T: Clone> {
    data: std::borrow::Cow<'a, [T]>,
    width: usize,
    height: usize,
    row_stride: usize,
}

impl<'py> ImageArg<'py> {
    /// Checks type, dtype (TypeError) and dimensionality (ValueError) of `obj`.
    pub fn extract(what: &str, obj: &Bound<'py, PyAny>) -> PyResult<Self> {
        let py = obj.py();
        let arr = obj.cast::<PyUntypedArray>().map_err(|_| {
            PyTypeError::new_err(format!(
                "{what}: expected a 2-D numpy array of uint8 or uint16, got {}",
                obj.get_type().name().map_or("?".into(), |n| n.to_string())
            ))
        })?;
        let dtype = arr.dtype();
        let is_u8 = dtype.is_equiv_to(&numpy::dtype::<u8>(py));
        let is_u16 = dtype.is_equiv_to(&numpy::dtype::<u16>(py));
        if !is_u8 && !is_u16 {
            return Err(PyTypeError::new_err(format!(
                "{what}: expected dtype uint8 or uint16, got {}",
                dtype.str()?
            )));
        }
        if arr.ndim() != 2 {
            return Err(PyValueError::new_err(format!(
                "{what}: expected a 2-D (height, width) mono image, got shape {:?}",
                arr.shape()
            )));
        }
        Ok(if is_u8 {
            ImageArg::U8(readable_image(obj)?)
        } else {
            ImageArg::U16(readable_image(obj)?)
        })
    }

    pub fn pixels(&self) -> Pixels<'_> {
        match self {
            ImageArg::U8(a) => Pixels::U8(view_data(a)),
            ImageArg::U16(a) => Pixels::U16(view_data(a)),
        }
    }
}

/// `obj` borrowed read-only, or a copy of it when it cannot be read in place.
fn readable_image<'py, T: Element>(obj: &Bound<'py, PyAny>) -> PyResult<PyReadonlyArray2<'py, T>> {
    let array: PyReadonlyArray2<'py, T> = obj.extract()?;
    if in_place_readable(&array) {
        Ok(array)
    } else {
        obj.call_method0("copy")?.extract()
    }
}

fn view_data<'a, T: Element + Copy>(arr: &'a PyReadonlyArray2<'_, T>) -> ViewData<'a, T> {
    let a = arr.as_array();
    let (height, width) = a.dim();
    let strides = a.strides();
    if height > 0 && width > 0 && strides[1] == 1 && strides[0] >= width as isize {
        let row_stride = strides[0] as usize;
        let len = (height - 1) * row_stride + width;
        // SAFETY: the array is borrowed read-only for 'a; rows of `width` unit-strided elements
        // start `row_stride` apart, so the first `len` elements from the base lie in its buffer.
        let data = unsafe { std::slice::from_raw_parts(a.as_ptr(), len) };
        ViewData {
            data: std::borrow::Cow::Borrowed(data),
            width,
            height,
            row_stride,
        }
    } else {
        ViewData {
            data: std::borrow::Cow::Owned(a.iter().copied().collect()),
            width,
            height,
            row_stride: width,
        }
    }
}

impl<T: Pixel> ViewData<'_, T> {
    fn view(&self) -> CoreResult<ImageView<'_, T>> {
        ImageView::new(&self.data, self.width, self.height, self.row_stride)
    }
}

impl Pixels<'_> {
    pub fn view(&self) -> CoreResult<AnyView<'_>> {
        Ok(match self {
            Pixels::U8(d) => AnyView::U8(d.view()?),
            Pixels::U16(d) => AnyView::U16(d.view()?),
        })
    }
}

/// Runs `f` on the image's view with the GIL released.
pub fn detached<R: Send, E: Into<Error> + Send>(
    py: Python<'_>,
    image: &ImageArg<'_>,
    f: impl Fn(&AnyView<'_>) -> std::result::Result<R, E> + Send + Sync,
) -> Result<R> {
    let pixels = image.pixels();
    let view = pixels.view()?;
    py.detach(|| f(&view)).map_err(Into::into)
}

/// `$body` with `$v` bound to the typed view inside an [`AnyView`]: the one dispatch over the
/// pixel types (the body is compiled once per type).
macro_rules! on_pixels {
    ($view:expr, $v:ident => $body:expr) => {
        match $view {
            $crate::convert::AnyView::U8($v) => $body,
            $crate::convert::AnyView::U16($v) => $body,
        }
    };
}
pub(crate) use on_pixels;
