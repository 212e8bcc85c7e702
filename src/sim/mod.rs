//! The simulation and its stage schedule (placeholder, being written).
