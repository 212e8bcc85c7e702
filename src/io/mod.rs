//! Outputs and inputs at the edge of the solver: the output folder (summary.json, series.csv),
//! PNG figures, and the live stream sinks ([`sinks`]: zenoh; later ROS 2 and the rerun recording).

pub mod bed;
pub mod live;
pub mod output;
pub mod plot;
pub mod sinks;

pub use output::{OutputDir, OutputError, SeriesWriter, Summary};
