//! Case files (placeholder, being written).

pub mod problems;
pub use problems::{Problem, Problems};
