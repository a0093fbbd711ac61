//! `_core.Field`: an immutable displacement field with its warps.

use std::sync::Arc;

use elasticwarp_core::error::{try_collect, try_filled};
use elasticwarp_core::landmarks::recover_landmarks;
use elasticwarp_core::remap::warp_image;
use elasticwarp_core::rng::sample_impulses;
use elasticwarp_core::{Border, DisplacementField, Executor, Impulses, Method};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays::{
    array2, contiguous, extract_image, flags, image_kernel, new_array, rows2, AnyImage, Pixel,
};
use crate::errors::{detached, to_py};

/// Output landmarks (K, 2) and their visibility (K,).
pub type Recovered<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<bool>>);

/// A displacement field (dx, dy) in pixels on an H x W grid, with its impulses when it was
/// built from them. Immutable.
#[pyclass(frozen, module = "elasticwarp._core", name = "Field")]
pub struct PyField {
    /// Shared with the chains that use it.
    pub field: Arc<DisplacementField>,
    /// Empty for a field from arrays.
    pub impulses: Impulses,
}

fn plane<'py>(
    py: Python<'py>,
    field: &DisplacementField,
    axis: usize,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let values = field.plane(axis).map_err(to_py)?;
    new_array(py, &[field.height(), field.width()], values)
}

fn warp_typed<'py, T: Pixel>(
    py: Python<'py>,
    array: PyReadonlyArrayDyn<'py, T>,
    field: &DisplacementField,
    border: Border,
    fill: &[f64],
) -> PyResult<Bound<'py, PyAny>> {
    image_kernel(py, array, None, |image, executor| {
        warp_image(image, field, border, fill, executor)
    })
}

#[pymethods]
impl PyField {
    /// Samples `n_points` impulses with `seed` and evaluates the field (SPEC §1.1).
    #[staticmethod]
    fn sample(
        py: Python<'_>,
        height: usize,
        width: usize,
        n_points: usize,
        alpha: f64,
        sigma: f64,
        seed: u64,
    ) -> PyResult<Self> {
        let executor = Executor::configured().map_err(to_py)?;
        detached(py, || {
            let impulses = sample_impulses(height, width, n_points, alpha, seed)?;
            let field = DisplacementField::from_impulses(
                height, width, &impulses, alpha, sigma, &executor,
            )?;
            Ok(PyField {
                field: Arc::new(field),
                impulses,
            })
        })
    }

    /// Evaluates the field of given impulses: points (n, 2) as (x, y), values (n, 2) as (u, v).
    #[staticmethod]
    fn from_impulses(
        py: Python<'_>,
        height: usize,
        width: usize,
        points: PyReadonlyArray2<'_, f64>,
        values: PyReadonlyArray2<'_, f64>,
        alpha: f64,
        sigma: f64,
    ) -> PyResult<Self> {
        let impulses = Impulses {
            points: rows2("points", &points)?,
            values: rows2("values", &values)?,
        };
        let executor = Executor::configured().map_err(to_py)?;
        detached(py, || {
            let field = DisplacementField::from_impulses(
                height, width, &impulses, alpha, sigma, &executor,
            )?;
            Ok(PyField {
                field: Arc::new(field),
                impulses,
            })
        })
    }

    /// Wraps copies of float32 (H, W) arrays dx, dy (finite, same shape).
    #[staticmethod]
    fn from_arrays(dx: PyReadonlyArray2<'_, f32>, dy: PyReadonlyArray2<'_, f32>) -> PyResult<Self> {
        let (sx, sy) = (dx.shape().to_vec(), dy.shape().to_vec());
        if sx != sy {
            return Err(PyValueError::new_err(format!(
                "dx and dy must have the same shape, got {sx:?} and {sy:?}"
            )));
        }
        let field =
            DisplacementField::from_arrays(sx[0], sx[1], &contiguous(&dx)?, &contiguous(&dy)?)
                .map_err(to_py)?;
        Ok(PyField {
            field: Arc::new(field),
            impulses: Impulses::default(),
        })
    }

    /// Rows.
    #[getter]
    fn height(&self) -> usize {
        self.field.height()
    }

    /// Columns.
    #[getter]
    fn width(&self) -> usize {
        self.field.width()
    }

    /// Per-axis maximum |displacement| (max |dx|, max |dy|) in pixels.
    #[getter]
    fn bound(&self) -> (f64, f64) {
        let b = self.field.bound();
        (b[0], b[1])
    }

    /// A new (H, W) float32 copy of dx.
    fn dx<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        plane(py, &self.field, 0)
    }

    /// A new (H, W) float32 copy of dy.
    fn dy<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        plane(py, &self.field, 1)
    }

    /// Impulse positions (n, 2) float64 as (x, y); (0, 2) for a field from arrays.
    fn points<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        array2(py, &self.impulses.points)
    }

    /// Impulse values (n, 2) float64 as (u, v); (0, 2) for a field from arrays.
    fn values<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        array2(py, &self.impulses.values)
    }

    /// Backward bilinear warp `out(p) = image(p + d(p))`; returns a new array.
    fn warp_image<'py>(
        &self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        border: &str,
        fill: Vec<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let border = Border::parse(border).map_err(to_py)?;
        let field = &self.field;
        match extract_image("image", image)? {
            AnyImage::U8(a) => warp_typed(py, a, field, border, &fill),
            AnyImage::U16(a) => warp_typed(py, a, field, border, &fill),
            AnyImage::F32(a) => warp_typed(py, a, field, border, &fill),
            AnyImage::F64(a) => warp_typed(py, a, field, border, &fill),
        }
    }

    /// Output positions (K, 2) float64 and visibility (K,) bool of input landmarks;
    /// `visible=None` means all visible.
    fn warp_landmarks<'py>(
        &self,
        py: Python<'py>,
        landmarks: PyReadonlyArray2<'py, f64>,
        visible: Option<PyReadonlyArray1<'py, bool>>,
        method: &str,
        n_candidates: usize,
        max_residual: f64,
    ) -> PyResult<Recovered<'py>> {
        let method = Method::parse(method, n_candidates).map_err(to_py)?;
        let marks = rows2("landmarks", &landmarks)?;
        let visible: Vec<bool> = match visible {
            Some(given) => flags(&given)?,
            None => try_filled(marks.len(), true, "visibility").map_err(to_py)?,
        };
        let executor = Executor::configured().map_err(to_py)?;
        let field = &self.field;
        let recovered = detached(py, || {
            recover_landmarks(field, &marks, &visible, method, max_residual, &executor)
        })?;
        let points = try_collect(recovered.iter().map(|r| r.point), "landmarks").map_err(to_py)?;
        let shown =
            try_collect(recovered.iter().map(|r| r.visible), "visibility").map_err(to_py)?;
        Ok((array2(py, &points)?, shown.into_pyarray(py)))
    }
}
