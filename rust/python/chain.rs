//! `_core.Chain`: an immutable chain of affine and elastic stages (SPEC §3.1) with its image,
//! point, box and source-map evaluation.

use elasticwarp_core::chain::Chain;
use elasticwarp_core::error::{try_collect, try_filled};
use elasticwarp_core::{Border, Interpolation, Method};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays::{
    array2, extract_image, flags, image_kernel, new_array, rows2, AnyImage, Pixel,
};
use crate::errors::{detached, to_py};
use crate::field::{PyField, Recovered};

/// Output boxes (N, 4) and their validity (N,).
type Boxes<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<bool>>);

/// A chain of stages on an H x W input (immutable: every builder returns a new chain).
#[pyclass(frozen, module = "elasticwarp._core", name = "Chain")]
pub struct PyChain {
    chain: Chain,
}

fn wrap(chain: elasticwarp_core::Result<Chain>) -> PyResult<PyChain> {
    chain.map(|chain| PyChain { chain }).map_err(to_py)
}

fn apply_typed<'py, T: Pixel>(
    py: Python<'py>,
    array: numpy::PyReadonlyArrayDyn<'py, T>,
    chain: &Chain,
    border: Border,
    fill: &[f64],
    interpolation: Interpolation,
    antialias: bool,
) -> PyResult<Bound<'py, PyAny>> {
    image_kernel(py, array, Some(chain.shape()), |image, executor| {
        chain.apply_image(image, border, fill, interpolation, antialias, executor)
    })
}

#[pymethods]
impl PyChain {
    /// The identity on a `height x width` input.
    #[new]
    fn new(height: usize, width: usize) -> PyResult<Self> {
        wrap(Chain::new(height, width))
    }

    /// Output (height, width).
    #[getter]
    fn shape(&self) -> (usize, usize) {
        self.chain.shape()
    }

    /// Input (height, width).
    #[getter]
    fn input_shape(&self) -> (usize, usize) {
        self.chain.input_shape()
    }

    /// Number of stages.
    #[getter]
    fn n_stages(&self) -> usize {
        self.chain.stages().len()
    }

    /// Appends a forward affine map (6 values, row-major 2 x 3) onto `out_shape` (or the
    /// current shape).
    fn affine(&self, matrix: [f64; 6], out_shape: Option<(usize, usize)>) -> PyResult<Self> {
        wrap(self.chain.affine(matrix, out_shape))
    }

    /// Appends a rotation (see `Rotation::new` of the core).
    fn rotate(&self, angle_deg: f64, center: Option<(f64, f64)>, expand: bool) -> PyResult<Self> {
        wrap(
            self.chain
                .rotate(angle_deg, center.map(|(x, y)| [x, y]), expand),
        )
    }

    /// Appends a crop whose output (0, 0) is the current (x, y).
    fn crop(&self, x: f64, y: f64, width: usize, height: usize) -> PyResult<Self> {
        wrap(self.chain.crop(x, y, width, height))
    }

    /// Appends a resize (cv2.resize pixel-centre convention).
    fn resize(&self, height: usize, width: usize) -> PyResult<Self> {
        wrap(self.chain.resize(height, width))
    }

    /// Appends an elastic warp by `field` (of the current shape).
    fn elastic(&self, py: Python<'_>, field: &PyField) -> PyResult<Self> {
        wrap(self.chain.elastic(field.dense(py)?))
    }

    /// Resamples `image` once through the chain; returns a new array of the output shape.
    fn apply_image<'py>(
        &self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        border: &str,
        fill: Vec<f64>,
        interpolation: &str,
        antialias: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let border = Border::parse(border).map_err(to_py)?;
        let interpolation = Interpolation::parse(interpolation).map_err(to_py)?;
        let chain = &self.chain;
        let (f, i, a) = (&fill[..], interpolation, antialias);
        match extract_image("image", image)? {
            AnyImage::U8(x) => apply_typed(py, x, chain, border, f, i, a),
            AnyImage::U16(x) => apply_typed(py, x, chain, border, f, i, a),
            AnyImage::F32(x) => apply_typed(py, x, chain, border, f, i, a),
            AnyImage::F64(x) => apply_typed(py, x, chain, border, f, i, a),
        }
    }

    /// Output points (K, 2) float64 and visibility (K,) of input points (K, 2).
    fn apply_points<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'py, f64>,
        visible: Option<PyReadonlyArray1<'py, bool>>,
        method: &str,
        n_candidates: usize,
        max_residual: f64,
    ) -> PyResult<Recovered<'py>> {
        let method = Method::parse(method, n_candidates).map_err(to_py)?;
        let points = rows2("points", &points)?;
        let visible: Vec<bool> = match visible {
            Some(given) => flags(&given)?,
            None => try_filled(points.len(), true, "visibility").map_err(to_py)?,
        };
        let executor = elasticwarp_core::Executor::configured().map_err(to_py)?;
        let chain = &self.chain;
        let moved = detached(py, || {
            chain.apply_points(&points, &visible, method, max_residual, &executor)
        })?;
        let coordinates = try_collect(moved.iter().map(|m| m.0), "points").map_err(to_py)?;
        let shown = try_collect(moved.iter().map(|m| m.1), "visibility").map_err(to_py)?;
        Ok((array2(py, &coordinates)?, shown.into_pyarray(py)))
    }

    /// Output boxes (N, 4) float64 (NaN where invalid) and validity (N,) of input boxes (N, 4).
    fn apply_boxes<'py>(
        &self,
        py: Python<'py>,
        boxes: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Boxes<'py>> {
        let view = boxes.as_array();
        if view.ncols() != 4 {
            return Err(PyValueError::new_err(format!(
                "boxes must have shape (N, 4), got {:?}",
                view.shape()
            )));
        }
        let rows = try_collect(
            view.rows().into_iter().map(|r| [r[0], r[1], r[2], r[3]]),
            "boxes",
        )
        .map_err(to_py)?;
        let executor = elasticwarp_core::Executor::configured().map_err(to_py)?;
        let chain = &self.chain;
        let images = detached(py, || chain.apply_boxes(&rows, &executor))?;
        let flat = try_collect(images.iter().map(|b| b.unwrap_or([f64::NAN; 4])), "boxes")
            .map_err(to_py)?
            .into_flattened();
        let valid = try_collect(images.iter().map(Option::is_some), "boxes").map_err(to_py)?;
        let array = numpy::ndarray::Array2::from_shape_vec((rows.len(), 4), flat)
            .map_err(|e| PyValueError::new_err(format!("internal shape error: {e}")))?;
        Ok((array.into_pyarray(py), valid.into_pyarray(py)))
    }

    /// The source S(p) (x, y) of every output pixel as a new (H, W, 2) float64 array.
    fn source_map<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let executor = elasticwarp_core::Executor::configured().map_err(to_py)?;
        let chain = &self.chain;
        let sources = detached(py, || chain.source_map(&executor))?;
        let (h, w) = chain.shape();
        new_array(py, &[h, w, 2], sources.into_flattened())
    }
}
