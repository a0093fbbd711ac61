//! `_core.warp_batch`: the elastic warp of many samples in one call (SPEC §3.2), parallel over
//! samples with the GIL released; sample b is bit-identical to `warp(seed=seeds[b])`.

use std::borrow::Cow;

use elasticwarp_core::error::try_filled;
use elasticwarp_core::landmarks::{recover_landmarks, Recovered};
use elasticwarp_core::remap::warp_image;
use elasticwarp_core::rng::sample_impulses;
use elasticwarp_core::{Border, DisplacementField, Executor, Image, Impulses, Method, Result};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::arrays::{
    array2, contiguous, extract_image, flags, image_dims, new_array, rows2, AnyImage,
};
use crate::errors::{detached, to_py};
use crate::field::PyField;

/// Estimated single-thread time (ns) of a sample: per pixel (field of the paper's three
/// impulses and a three-channel remap) and per landmark.
const NS_PER_PIXEL: f64 = 5.0;
const NS_PER_LANDMARK: f64 = 10_000.0;

/// A borrowed sample's pixels.
enum Pixels<'a> {
    U8(Cow<'a, [u8]>),
    U16(Cow<'a, [u16]>),
    F32(Cow<'a, [f32]>),
    F64(Cow<'a, [f64]>),
}

/// A warped sample's pixels.
enum Warped {
    U8(Vec<u8>),
    U16(Vec<u16>),
    F32(Vec<f32>),
    F64(Vec<f64>),
}

struct Job<'a> {
    pixels: Pixels<'a>,
    shape: Vec<usize>,
    landmarks: Option<Vec<[f64; 2]>>,
    visible: Vec<bool>,
    seed: u64,
    fill: Vec<f64>,
}

struct Done {
    image: Warped,
    field: DisplacementField,
    impulses: Impulses,
    recovered: Option<Vec<Recovered>>,
}

/// The parameters shared by the samples.
struct Parameters {
    n_points: usize,
    alpha: f64,
    sigma: f64,
    border: Border,
    method: Method,
    max_residual: f64,
}

fn run(job: &Job<'_>, p: &Parameters) -> Result<Done> {
    let serial = &Executor::Serial;
    let (h, w, c) = image_dims(&job.shape);
    let impulses = sample_impulses(h, w, p.n_points, p.alpha, job.seed)?;
    let field = DisplacementField::from_impulses(h, w, &impulses, p.alpha, p.sigma, serial)?;
    let fill = &job.fill[..];
    let image = match &job.pixels {
        Pixels::U8(d) => Warped::U8(warp_image(
            Image::new(d, h, w, c)?,
            &field,
            p.border,
            fill,
            serial,
        )?),
        Pixels::U16(d) => Warped::U16(warp_image(
            Image::new(d, h, w, c)?,
            &field,
            p.border,
            fill,
            serial,
        )?),
        Pixels::F32(d) => Warped::F32(warp_image(
            Image::new(d, h, w, c)?,
            &field,
            p.border,
            fill,
            serial,
        )?),
        Pixels::F64(d) => Warped::F64(warp_image(
            Image::new(d, h, w, c)?,
            &field,
            p.border,
            fill,
            serial,
        )?),
    };
    let recovered = match &job.landmarks {
        None => None,
        Some(marks) => Some(recover_landmarks(
            &field,
            marks,
            &job.visible,
            p.method,
            p.max_residual,
            serial,
        )?),
    };
    Ok(Done {
        image,
        field,
        impulses,
        recovered,
    })
}

/// One result: (image, landmarks or None, visible or None, field).
type Sample<'py> = (
    Bound<'py, PyAny>,
    Option<Bound<'py, PyArray2<f64>>>,
    Option<Bound<'py, PyArray1<bool>>>,
    Py<PyField>,
);

/// Warps every sample (images: arrays of any shapes and dtypes; landmarks / visible: one
/// entry or None per sample; fills: the checked fill per sample) with its seed.
#[pyfunction]
#[pyo3(signature = (images, landmarks, visible, seeds, fills, n_points, alpha, sigma, border, method, n_candidates, max_residual))]
#[allow(clippy::too_many_arguments)]
pub fn warp_batch<'py>(
    py: Python<'py>,
    images: Vec<Bound<'py, PyAny>>,
    landmarks: Vec<Option<PyReadonlyArray2<'py, f64>>>,
    visible: Vec<Option<PyReadonlyArray1<'py, bool>>>,
    seeds: Vec<u64>,
    fills: Vec<Vec<f64>>,
    n_points: usize,
    alpha: f64,
    sigma: f64,
    border: &str,
    method: &str,
    n_candidates: usize,
    max_residual: f64,
) -> PyResult<Vec<Sample<'py>>> {
    let count = images.len();
    for (name, len) in [
        ("landmarks", landmarks.len()),
        ("visible", visible.len()),
        ("seeds", seeds.len()),
        ("fills", fills.len()),
    ] {
        if len != count {
            return Err(PyValueError::new_err(format!(
                "{name} must have one entry per image ({count}), got {len}"
            )));
        }
    }
    let parameters = Parameters {
        n_points,
        alpha,
        sigma,
        border: Border::parse(border).map_err(to_py)?,
        method: Method::parse(method, n_candidates).map_err(to_py)?,
        max_residual,
    };
    let arrays: Vec<AnyImage<'py>> = images
        .iter()
        .enumerate()
        .map(|(b, image)| extract_image(&format!("images[{b}]"), image))
        .collect::<PyResult<_>>()?;
    let mut jobs = Vec::with_capacity(count);
    let mut work_ns = 0.0;
    for (b, array) in arrays.iter().enumerate() {
        let shape = images[b].cast::<PyUntypedArray>()?.shape().to_vec();
        let pixels = match array {
            AnyImage::U8(a) => Pixels::U8(contiguous(a)?),
            AnyImage::U16(a) => Pixels::U16(contiguous(a)?),
            AnyImage::F32(a) => Pixels::F32(contiguous(a)?),
            AnyImage::F64(a) => Pixels::F64(contiguous(a)?),
        };
        let marks = match &landmarks[b] {
            Some(m) => Some(rows2(&format!("landmarks[{b}]"), m)?),
            None => None,
        };
        let k = marks.as_ref().map_or(0, Vec::len);
        let shown: Vec<bool> = match &visible[b] {
            Some(v) => flags(v)?,
            None => try_filled(k, true, "visibility").map_err(to_py)?,
        };
        let (h, w, _) = image_dims(&shape);
        work_ns += (h * w) as f64 * NS_PER_PIXEL + k as f64 * NS_PER_LANDMARK;
        jobs.push(Job {
            pixels,
            shape,
            landmarks: marks,
            visible: shown,
            seed: seeds[b],
            fill: fills[b].clone(),
        });
    }
    let executor = Executor::configured().map_err(to_py)?;
    let done = detached(py, || {
        executor
            .map(&jobs, work_ns, |job| run(job, &parameters))
            .into_iter()
            .collect::<Result<Vec<Done>>>()
    })?;
    done.into_iter()
        .zip(&jobs)
        .map(|(d, job)| {
            let image = match d.image {
                Warped::U8(v) => new_array(py, &job.shape, v)?.into_any(),
                Warped::U16(v) => new_array(py, &job.shape, v)?.into_any(),
                Warped::F32(v) => new_array(py, &job.shape, v)?.into_any(),
                Warped::F64(v) => new_array(py, &job.shape, v)?.into_any(),
            };
            let (marks, flags) = match d.recovered {
                None => (None, None),
                Some(r) => {
                    let points: Vec<[f64; 2]> = r.iter().map(|x| x.point).collect();
                    let flags: Vec<bool> = r.iter().map(|x| x.visible).collect();
                    (Some(array2(py, &points)?), Some(flags.into_pyarray(py)))
                }
            };
            let field = Py::new(py, PyField::of_dense(d.field, d.impulses))?;
            Ok((image, marks, flags, field))
        })
        .collect()
}
