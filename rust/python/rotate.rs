//! `_core.rotate`: rotation of an image with landmarks and bbox.

use elasticwarp_core::{rotate, Border, Error, Rotation};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays::{extract_image, image_dims, image_kernel, rows2, AnyImage, Pixel};
use crate::errors::to_py;

type Rotated<'py> = (
    Bound<'py, PyAny>,
    Option<Bound<'py, PyArray2<f64>>>,
    Option<Bound<'py, PyArray1<f64>>>,
    Bound<'py, PyArray2<f64>>,
);

fn rotate_typed<'py, T: Pixel>(
    py: Python<'py>,
    array: PyReadonlyArrayDyn<'py, T>,
    rotation: &Rotation,
    border: Border,
    fill: &[f64],
) -> PyResult<Bound<'py, PyAny>> {
    let size = Some((rotation.height, rotation.width));
    image_kernel(py, array, size, |image, executor| {
        rotate(image, rotation, border, fill, executor)
    })
}

/// Rotates `image` counter-clockwise on screen by `angle_deg` about `center` (default: bbox
/// centre, else the image centre ((W-1)/2, (H-1)/2)); returns (image, landmarks, bbox,
/// matrix) with the 2 x 3 forward matrix.
#[pyfunction]
#[pyo3(signature = (image, landmarks, bbox, angle_deg, center, expand, border, fill))]
#[allow(clippy::too_many_arguments)]
pub fn rotate_image<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    landmarks: Option<PyReadonlyArray2<'py, f64>>,
    bbox: Option<PyReadonlyArray1<'py, f64>>,
    angle_deg: f64,
    center: Option<(f64, f64)>,
    expand: bool,
    border: &str,
    fill: Vec<f64>,
) -> PyResult<Rotated<'py>> {
    let border = Border::parse(border).map_err(to_py)?;
    let typed = extract_image("image", image)?;
    let shape = image.cast::<numpy::PyUntypedArray>()?.shape().to_vec();
    let (h, w, _) = image_dims(&shape);
    let bbox = match bbox {
        None => None,
        Some(b) => {
            let v: Vec<f64> = b.as_array().iter().copied().collect();
            match v.as_slice() {
                [x1, y1, x2, y2] if v.iter().all(|c| c.is_finite()) => Some([*x1, *y1, *x2, *y2]),
                _ => {
                    return Err(PyValueError::new_err(format!(
                        "bbox must be 4 finite numbers (x1, y1, x2, y2), got {v:?}"
                    )))
                }
            }
        }
    };
    // The centre of the bbox is computed without overflow (x1 / 2 + x2 / 2).
    let (center, from_bbox) = match (center, bbox) {
        (Some((x, y)), _) => ([x, y], false),
        (None, Some([x1, y1, x2, y2])) => ([x1 / 2.0 + x2 / 2.0, y1 / 2.0 + y2 / 2.0], true),
        (None, None) => ([(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0], false),
    };
    let rotation = Rotation::new(h, w, angle_deg, center, expand).map_err(|error| match error {
        // The user gave no centre: the bbox's is the one out of range.
        Error::InvalidArgument {
            argument: "center",
            reason,
        } if from_bbox => to_py(Error::invalid("bbox", format!("its centre {reason}"))),
        other => to_py(other),
    })?;
    let out = match typed {
        AnyImage::U8(a) => rotate_typed(py, a, &rotation, border, &fill)?,
        AnyImage::U16(a) => rotate_typed(py, a, &rotation, border, &fill)?,
        AnyImage::F32(a) => rotate_typed(py, a, &rotation, border, &fill)?,
        AnyImage::F64(a) => rotate_typed(py, a, &rotation, border, &fill)?,
    };
    let landmarks = match landmarks {
        None => None,
        Some(marks) => {
            let moved: Vec<f64> = rows2("landmarks", &marks)?
                .into_iter()
                .flat_map(|p| rotation.apply(p))
                .collect();
            let n = moved.len() / 2;
            let array = numpy::ndarray::Array2::from_shape_vec((n, 2), moved)
                .map_err(|e| PyValueError::new_err(format!("internal shape error: {e}")))?;
            Some(array.into_pyarray(py))
        }
    };
    let bbox = bbox.map(|b| rotation.bbox(b).to_vec().into_pyarray(py));
    let matrix = numpy::ndarray::Array2::from_shape_vec((2, 3), rotation.matrix.to_vec())
        .map_err(|e| PyValueError::new_err(format!("internal shape error: {e}")))?
        .into_pyarray(py);
    Ok((out, landmarks, bbox, matrix))
}
