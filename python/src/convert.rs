//! Images from Python arguments: a path decoded by `Image::load`, or a numpy array converted
//! the way `Image::load` converts the decoded samples of a file, so that a file and its
//! decoded pixels register identically.

use std::path::PathBuf;

use numpy::ndarray::ArrayViewD;
use numpy::{PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use xpoint::image::Scaled;
use xpoint::{Error, Image};

use crate::errors::{Failure, Kind, Outcome};

/// An image argument: a file to decode (after the GIL is released) or pixels already copied.
pub enum Source {
    /// A file path.
    File(PathBuf),
    /// Pixels converted from an array.
    Pixels(Image),
}

impl Source {
    /// Reads an argument: `str` or `os.PathLike` is a file; a numpy array of uint8, uint16
    /// or float32, shaped H×W (gray) or H×W×3 (RGB), is copied and converted now, while the
    /// array cannot change under us.
    pub fn extract(obj: &Bound<'_, PyAny>) -> Outcome<Self> {
        if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, u8>>() {
            return from_view(a.as_array(), level_u8).map(Source::Pixels);
        }
        if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, u16>>() {
            return from_view(a.as_array(), level_u16).map(Source::Pixels);
        }
        if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, f32>>() {
            return from_view(a.as_array(), |v| v).map(Source::Pixels);
        }
        if let Ok(a) = obj.cast::<PyUntypedArray>() {
            let dtype = a
                .dtype()
                .str()
                .map(|s| s.to_string())
                .unwrap_or_else(|_| "?".to_string());
            return Err(Failure::input(format!(
                "unsupported image dtype {dtype}: pass uint8, uint16 or float32 (native byte order)"
            )));
        }
        match obj.extract::<PathBuf>() {
            Ok(path) => Ok(Source::File(path)),
            Err(_) => Err(Failure::new(
                Kind::Type,
                format!(
                    "an image is a path (str or os.PathLike) or a numpy array, not {}",
                    type_name(obj)
                ),
            )),
        }
    }

    /// The image within the working size, as the CLI reads a file: decoded and, when larger,
    /// shrunk from its decoded samples (or refused without `downscale`); pixels from an array
    /// are shrunk from their floats. `what` names the image in errors.
    pub fn load_within(self, what: &str, max_pixels: usize, downscale: bool) -> Outcome<Scaled> {
        let fail = |e: Error| Failure::from_error(&e, &[]);
        match self {
            Source::File(path) => Image::load_within(&path, max_pixels, downscale).map_err(fail),
            Source::Pixels(image) => Scaled::fit(&image, what, max_pixels, downscale).map_err(fail),
        }
    }
}

/// An 8-bit sample as `Image::load` reads it (the image crate's `u8 → f32`: `v / 255`).
pub fn level_u8(v: u8) -> f32 {
    (v as f32 / u8::MAX as f32).clamp(0.0, 1.0)
}

/// A 16-bit sample as `Image::load` reads it (full precision: `v / 65535`).
pub fn level_u16(v: u16) -> f32 {
    (v as f32 / u16::MAX as f32).clamp(0.0, 1.0)
}

/// An image from an H×W or H×W×3 array, each sample through `level`, in row-major order
/// whatever the array's strides.
fn from_view<T: Copy>(view: ArrayViewD<'_, T>, level: impl Fn(T) -> f32) -> Outcome<Image> {
    let (height, width, channels) = match *view.shape() {
        [h, w] => (h, w, 1),
        [h, w, 3] => (h, w, 3),
        ref other => {
            return Err(Failure::input(format!(
                "an image array is H×W (gray) or H×W×3 (RGB), got shape {other:?}"
            )))
        }
    };
    let data: Vec<f32> = view.iter().map(|&v| level(v)).collect();
    if !data.iter().all(|v| v.is_finite()) {
        return Err(Failure::from_error(
            &Error::NonFinite("image array".into()),
            &[],
        ));
    }
    Image::new(width, height, channels, data).map_err(|e| Failure::from_error(&e, &[]))
}

/// The Python type name of `obj`, for messages.
fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "an unknown type".to_string())
}
