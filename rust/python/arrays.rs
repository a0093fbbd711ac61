//! Reading numpy inputs (any strides, read-only allowed, never modified) and building outputs.

use std::borrow::Cow;

use elasticwarp_core::error::{try_collect, try_with_capacity};
use elasticwarp_core::{Executor, Image, Result, Sample};
use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{
    Element, IntoPyArray, PyArray2, PyArrayDyn, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

use crate::errors::{detached, to_py};

/// Image dtypes the kernels accept.
pub const IMAGE_DTYPES: &str = "uint8, uint16, float32, float64";

/// An image of one of the supported dtypes.
pub enum AnyImage<'py> {
    /// uint8
    U8(PyReadonlyArrayDyn<'py, u8>),
    /// uint16
    U16(PyReadonlyArrayDyn<'py, u16>),
    /// float32
    F32(PyReadonlyArrayDyn<'py, f32>),
    /// float64
    F64(PyReadonlyArrayDyn<'py, f64>),
}

/// Checks that `obj` is a 2-D or 3-D non-empty array of a supported dtype.
pub fn extract_image<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<AnyImage<'py>> {
    let untyped = obj.cast::<PyUntypedArray>().map_err(|_| {
        let type_name = obj
            .get_type()
            .name()
            .map_or_else(|_| "?".to_string(), |n| n.to_string());
        PyTypeError::new_err(format!("{name} must be a numpy.ndarray, got {type_name}"))
    })?;
    let shape = untyped.shape();
    if !(2..=3).contains(&shape.len()) {
        return Err(PyValueError::new_err(format!(
            "{name} must be 2-D (H, W) or 3-D (H, W, C), got shape {shape:?}"
        )));
    }
    if shape.contains(&0) {
        return Err(PyValueError::new_err(format!(
            "{name} must not be empty, got shape {shape:?}"
        )));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'py, u8>>() {
        return Ok(AnyImage::U8(a));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'py, u16>>() {
        return Ok(AnyImage::U16(a));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'py, f32>>() {
        return Ok(AnyImage::F32(a));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'py, f64>>() {
        return Ok(AnyImage::F64(a));
    }
    Err(PyTypeError::new_err(format!(
        "{name} dtype must be one of {IMAGE_DTYPES} (native byte order), got {}",
        untyped.dtype()
    )))
}

/// `(height, width, channels)` of a 2-D or 3-D array.
pub fn image_dims(shape: &[usize]) -> (usize, usize, usize) {
    (shape[0], shape[1], shape.get(2).copied().unwrap_or(1))
}

/// The array's values in row-major order, borrowed when C-contiguous, copied otherwise
/// (MemoryError when the copy cannot be allocated).
pub fn contiguous<'a, T: Element + Copy, D: numpy::ndarray::Dimension>(
    array: &'a numpy::PyReadonlyArray<'_, T, D>,
) -> PyResult<Cow<'a, [T]>> {
    // `as_slice` also accepts Fortran order, whose memory order is not row-major.
    match array.as_slice() {
        Ok(slice) if array.is_c_contiguous() => Ok(Cow::Borrowed(slice)),
        _ => Ok(Cow::Owned(
            try_collect(array.as_array().iter().copied(), "contiguous copy").map_err(to_py)?,
        )),
    }
}

/// A copy of a 1-D bool array (MemoryError when it cannot be allocated).
pub fn flags(array: &numpy::PyReadonlyArray1<'_, bool>) -> PyResult<Vec<bool>> {
    try_collect(array.as_array().iter().copied(), "visibility").map_err(to_py)
}

/// A new numpy array of `shape` owning `data`.
pub fn new_array<'py, T: Element>(
    py: Python<'py>,
    shape: &[usize],
    data: Vec<T>,
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let array = ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| PyValueError::new_err(format!("internal shape error: {e}")))?;
    Ok(array.into_pyarray(py))
}

/// A new (n, 2) float64 array of `rows`.
pub fn array2<'py>(py: Python<'py>, rows: &[[f64; 2]]) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let mut flat = try_with_capacity(rows.len().saturating_mul(2), "points").map_err(to_py)?;
    flat.extend(rows.iter().flatten());
    let array = numpy::ndarray::Array2::from_shape_vec((rows.len(), 2), flat)
        .map_err(|e| PyValueError::new_err(format!("internal shape error: {e}")))?;
    Ok(array.into_pyarray(py))
}

/// Checks a real (n, 2) array and returns its rows.
pub fn rows2(name: &str, array: &numpy::PyReadonlyArray2<'_, f64>) -> PyResult<Vec<[f64; 2]>> {
    let view = array.as_array();
    if view.ncols() != 2 {
        return Err(PyValueError::new_err(format!(
            "{name} must have shape (K, 2), got {:?}",
            view.shape()
        )));
    }
    try_collect(view.rows().into_iter().map(|r| [r[0], r[1]]), "points").map_err(to_py)
}

/// Marker for the dtypes with a kernel.
pub trait Pixel: Sample + Element {}
impl<T: Sample + Element> Pixel for T {}

/// Runs an image kernel on `array` (borrowed when C-contiguous) with the GIL released and
/// returns its output as a new array: `out_size` (rows, columns) of the output, or None for
/// the input's, and the input's channel axis.
pub fn image_kernel<'py, T: Pixel>(
    py: Python<'py>,
    array: PyReadonlyArrayDyn<'py, T>,
    out_size: Option<(usize, usize)>,
    kernel: impl FnOnce(Image<'_, T>, &Executor) -> Result<Vec<T>> + Send,
) -> PyResult<Bound<'py, PyAny>> {
    let shape = array.shape().to_vec();
    let (h, w, c) = image_dims(&shape);
    let data = contiguous(&array)?;
    let data: &[T] = &data;
    let executor = Executor::configured().map_err(to_py)?;
    let out = detached(py, || kernel(Image::new(data, h, w, c)?, &executor))?;
    let mut out_shape = shape.clone();
    if let Some((rows, columns)) = out_size {
        out_shape[0] = rows;
        out_shape[1] = columns;
    }
    Ok(new_array(py, &out_shape, out)?.into_any())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_dims_reads_a_missing_channel_axis_as_one() {
        assert_eq!(image_dims(&[4, 5]), (4, 5, 1));
        assert_eq!(image_dims(&[4, 5, 3]), (4, 5, 3));
    }
}
