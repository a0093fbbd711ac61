//! Pure-Rust kernels of elastic warping with landmark recovery.
//!
//! Conventions: points are `(x, y) = (column, row)` in pixels, pixel centres at integer
//! coordinates, origin top-left; images are row-major `H x W x C` buffers.

pub mod chain;
pub mod error;
pub mod field;
pub mod landmarks;
pub mod parallel;
pub mod remap;
pub mod rng;
pub mod rotate;

pub use chain::Chain;
pub use error::{Error, Result};
pub use field::{peak_displacement, DisplacementField, Impulses};
pub use landmarks::{recover_landmarks, Method, Recovered};
pub use parallel::Executor;
pub use remap::{Border, Image, Interpolation, Sample};
pub use rotate::{rotate, Rotation};
