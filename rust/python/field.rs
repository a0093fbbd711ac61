//! `_core.Field`: an immutable displacement field with its warps.

use std::sync::{Arc, OnceLock};

use elasticwarp_core::error::{try_collect, try_filled};
use elasticwarp_core::field::ImpulseField;
use elasticwarp_core::landmarks::recover_landmarks;
use elasticwarp_core::remap::{warp_image, warp_image_impulses};
use elasticwarp_core::rng::sample_impulses;
use elasticwarp_core::{Border, DisplacementField, Executor, Impulses, Method};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use crate::arrays::{
    array2, contiguous, extract_image, flags, image_kernel, new_array, rows2, AnyImage, Pixel,
};
use crate::errors::{detached, to_py};

/// Output landmarks (K, 2) and their visibility (K,).
pub type Recovered<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<bool>>);

/// A displacement field (dx, dy) in pixels on an H x W grid, with its impulses when it was
/// built from them. Immutable. A field of impulses is kept in separable form and its dense
/// grid evaluated on first use (the same bits whenever it is), so that
/// [`PyField::warp_image_unstored`] can warp without it.
#[pyclass(frozen, module = "elasticwarp._core", name = "Field")]
pub struct PyField {
    /// (height, width).
    shape: (usize, usize),
    /// The dense grid (shared with the chains that use it), once evaluated.
    dense: OnceLock<Arc<DisplacementField>>,
    /// The separable form of a field of impulses whose grid is certainly finite (None for
    /// other fields, whose grid is evaluated at once).
    separable: Option<ImpulseField>,
    /// Empty for a field from arrays.
    pub impulses: Impulses,
}

impl PyField {
    /// A field of its dense grid.
    pub fn of_dense(field: DisplacementField, impulses: Impulses) -> Self {
        PyField {
            shape: (field.height(), field.width()),
            dense: OnceLock::from(Arc::new(field)),
            separable: None,
            impulses,
        }
    }

    /// A field of impulses: kept separable when its grid is certainly finite
    /// ([`ImpulseField::certainly_finite`]), otherwise evaluated now (which reports an
    /// overflow of float32).
    fn of_impulses(
        field: ImpulseField,
        impulses: Impulses,
        executor: &Executor,
    ) -> elasticwarp_core::Result<Self> {
        if field.certainly_finite() {
            return Ok(PyField {
                shape: (field.height(), field.width()),
                dense: OnceLock::new(),
                separable: Some(field),
                impulses,
            });
        }
        Ok(Self::of_dense(field.evaluate(executor)?, impulses))
    }

    /// The dense grid, evaluated on first use (without the GIL).
    pub fn dense(&self, py: Python<'_>) -> PyResult<Arc<DisplacementField>> {
        if let Some(field) = self.dense.get() {
            return Ok(Arc::clone(field));
        }
        let Some(separable) = &self.separable else {
            return Err(PyRuntimeError::new_err(
                "elasticwarp internal error (please report it): a field without its grid",
            ));
        };
        let executor = Executor::configured().map_err(to_py)?;
        let field = detached(py, || separable.evaluate(&executor))?;
        // Another thread may have set it meanwhile: the same bits either way.
        Ok(Arc::clone(self.dense.get_or_init(|| Arc::new(field))))
    }
}

fn plane<'py>(
    py: Python<'py>,
    field: &DisplacementField,
    axis: usize,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let values = field.plane(axis).map_err(to_py)?;
    new_array(py, &[field.height(), field.width()], values)
}

/// A field as a warp reads it.
#[derive(Clone, Copy)]
enum Grid<'a> {
    Dense(&'a DisplacementField),
    Separable(&'a ImpulseField),
}

fn warp_typed<'py, T: Pixel>(
    py: Python<'py>,
    array: PyReadonlyArrayDyn<'py, T>,
    field: Grid<'_>,
    border: Border,
    fill: &[f64],
) -> PyResult<Bound<'py, PyAny>> {
    image_kernel(py, array, None, |image, executor| match field {
        Grid::Dense(field) => warp_image(image, field, border, fill, executor),
        Grid::Separable(field) => warp_image_impulses(image, field, border, fill, executor),
    })
}

fn warp_any<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    field: Grid<'_>,
    border: Border,
    fill: &[f64],
) -> PyResult<Bound<'py, PyAny>> {
    match extract_image("image", image)? {
        AnyImage::U8(a) => warp_typed(py, a, field, border, fill),
        AnyImage::U16(a) => warp_typed(py, a, field, border, fill),
        AnyImage::F32(a) => warp_typed(py, a, field, border, fill),
        AnyImage::F64(a) => warp_typed(py, a, field, border, fill),
    }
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
            let field = ImpulseField::new(height, width, &impulses, alpha, sigma)?;
            PyField::of_impulses(field, impulses, &executor)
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
            let field = ImpulseField::new(height, width, &impulses, alpha, sigma)?;
            PyField::of_impulses(field, impulses.clone(), &executor)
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
        Ok(PyField::of_dense(field, Impulses::default()))
    }

    /// Rows.
    #[getter]
    fn height(&self) -> usize {
        self.shape.0
    }

    /// Columns.
    #[getter]
    fn width(&self) -> usize {
        self.shape.1
    }

    /// Per-axis maximum |displacement| (max |dx|, max |dy|) in pixels.
    #[getter]
    fn bound(&self, py: Python<'_>) -> PyResult<(f64, f64)> {
        let b = self.dense(py)?.bound();
        Ok((b[0], b[1]))
    }

    /// A new (H, W) float32 copy of dx.
    fn dx<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        plane(py, &*self.dense(py)?, 0)
    }

    /// A new (H, W) float32 copy of dy.
    fn dy<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        plane(py, &*self.dense(py)?, 1)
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
        let field = Grid::Dense(&*self.dense(py)?);
        warp_any(py, image, field, border, &fill)
    }

    /// [`Self::warp_image`] without evaluating the dense grid when it is not yet (the field of
    /// impulses is evaluated a run at a time inside the resampling, the same bits): for a
    /// caller that warps one image and may never read the field.
    fn warp_image_unstored<'py>(
        &self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        border: &str,
        fill: Vec<f64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let border = Border::parse(border).map_err(to_py)?;
        match (self.dense.get(), &self.separable) {
            (None, Some(separable)) => {
                warp_any(py, image, Grid::Separable(separable), border, &fill)
            }
            _ => warp_any(py, image, Grid::Dense(&*self.dense(py)?), border, &fill),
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
        let field = &*self.dense(py)?;
        let recovered = detached(py, || {
            recover_landmarks(field, &marks, &visible, method, max_residual, &executor)
        })?;
        let points = try_collect(recovered.iter().map(|r| r.point), "landmarks").map_err(to_py)?;
        let shown =
            try_collect(recovered.iter().map(|r| r.visible), "visibility").map_err(to_py)?;
        Ok((array2(py, &points)?, shown.into_pyarray(py)))
    }
}
