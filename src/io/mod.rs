//! Outputs and inputs at the edge of the solver.

pub mod plot;
