//! Thread-count setting and the fork hook.

use elasticwarp_core::parallel;
use pyo3::prelude::*;

use crate::errors::to_py;

/// Sets the number of worker threads of the kernels (1 = serial in the calling thread).
#[pyfunction]
pub fn set_num_threads(n: usize) -> PyResult<()> {
    parallel::set_num_threads(n).map_err(to_py)
}

/// The number of worker threads of the kernels.
#[pyfunction]
pub fn get_num_threads() -> usize {
    parallel::num_threads()
}

/// Forgets the pool inherited through fork(); the child builds its own on first use.
#[pyfunction]
pub fn _reset_after_fork() {
    parallel::reset_after_fork();
}
