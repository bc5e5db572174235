//! Results as numpy arrays and plain Python values, in the layout that the `.pyi` stubs and
//! the docstrings of the Python package describe.

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use xpoint::{Features, Image, Registration};

/// Columns of the keypoint array.
const KEYPOINT_COLUMNS: usize = 5;

/// `(N, 5)` float32: x, y, score, scale, angle (NaN where the detector has no scale or angle).
pub fn keypoints<'py>(py: Python<'py>, f: &Features) -> PyResult<Bound<'py, PyAny>> {
    let data: Vec<f32> = f
        .keypoints
        .iter()
        .flat_map(|k| {
            [
                k.x,
                k.y,
                k.score,
                k.scale.unwrap_or(f32::NAN),
                k.angle.unwrap_or(f32::NAN),
            ]
        })
        .collect();
    let rows = f.keypoints.len();
    Ok(PyArray1::from_vec(py, data)
        .reshape([rows, KEYPOINT_COLUMNS])?
        .into_any())
}

/// `(N, D)` float32, one row per keypoint; `(N, 0)` when the detector does not describe.
pub fn descriptors<'py>(py: Python<'py>, f: &Features) -> PyResult<Bound<'py, PyAny>> {
    let rows = f.keypoints.len();
    let (dim, data) = match &f.descriptors {
        Some(d) => (d.dim(), d.as_slice().to_vec()),
        None => (0, Vec::new()),
    };
    Ok(PyArray1::from_vec(py, data)
        .reshape([rows, dim])?
        .into_any())
}

/// Everything a registration produced, as the keyword arguments of `xpoint.Registration`.
pub fn registration<'py>(py: Python<'py>, reg: &Registration) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    let h = match reg.homography() {
        Some(h) => {
            let rows = h.to_rows();
            let flat: Vec<f64> = rows.iter().flatten().copied().collect();
            Some(PyArray1::from_vec(py, flat).reshape([3, 3])?)
        }
        None => None,
    };
    out.set_item("H", h)?;
    let m = &reg.matches.matches;
    let pairs: Vec<i64> = m
        .iter()
        .flat_map(|m| [m.query as i64, m.train as i64])
        .collect();
    out.set_item(
        "matches",
        PyArray1::from_vec(py, pairs).reshape([m.len(), 2])?,
    )?;
    let distances: Vec<f32> = m.iter().map(|m| m.distance).collect();
    out.set_item("distances", PyArray1::from_vec(py, distances))?;
    out.set_item(
        "inliers",
        PyArray1::from_vec(py, reg.estimate.inliers.clone()),
    )?;
    out.set_item("reason", reg.estimate.reason.clone())?;
    out.set_item(
        "keypoints",
        (keypoints(py, &reg.first)?, keypoints(py, &reg.second)?),
    )?;
    let timings = PyDict::new(py);
    timings.set_item("detect_ms", reg.timings.detect_ms)?;
    timings.set_item("match_ms", reg.timings.match_ms)?;
    timings.set_item("estimate_ms", reg.timings.estimate_ms)?;
    out.set_item("timings", timings)?;
    Ok(out)
}

/// The pixels of an image: `(H, W)` for gray, `(H, W, 3)` for RGB, float32.
pub fn pixels<'py>(py: Python<'py>, image: Image) -> PyResult<Bound<'py, PyAny>> {
    let (h, w, c) = (image.height(), image.width(), image.channels());
    let flat = PyArray1::from_vec(py, image.into_data());
    Ok(if c == 1 {
        flat.reshape([h, w])?.into_any()
    } else {
        flat.reshape([h, w, c])?.into_any()
    })
}
