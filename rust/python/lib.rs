//! `elasticwarp._core`: the thin pyo3 layer over `elasticwarp-core`. It validates what it
//! receives, releases the GIL for the kernels and returns new numpy arrays; the public API is
//! `python/elasticwarp/__init__.py`.

mod arrays;
mod batch;
mod chain;
mod errors;
mod field;
mod rotate;
mod threads;

use pyo3::prelude::*;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<field::PyField>()?;
    m.add_class::<chain::PyChain>()?;
    m.add(
        "ANTIALIAS_SHRINK",
        elasticwarp_core::chain::antialias::ANTIALIAS_SHRINK,
    )?;
    m.add(
        "MAX_IMPULSE_WORK",
        elasticwarp_core::field::MAX_IMPULSE_WORK,
    )?;
    m.add(
        "MAX_CENTER_DISTANCE",
        elasticwarp_core::rotate::MAX_CENTER_DISTANCE,
    )?;
    m.add(
        "MIN_PARALLEL_NS",
        elasticwarp_core::parallel::MIN_PARALLEL_NS,
    )?;
    m.add_function(wrap_pyfunction!(batch::warp_batch, m)?)?;
    m.add_function(wrap_pyfunction!(rotate::rotate_image, m)?)?;
    m.add_function(wrap_pyfunction!(threads::set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(threads::get_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(threads::_reset_after_fork, m)?)?;
    Ok(())
}
