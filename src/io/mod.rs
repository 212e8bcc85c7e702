//! Outputs and inputs at the edge of the solver: the output folder (summary.json, series.csv),
//! PNG figures; later the rerun recording and the zenoh / ROS 2 sinks.

pub mod bed;
pub mod output;
pub mod plot;

pub use output::{OutputDir, OutputError, SeriesWriter, Summary};
