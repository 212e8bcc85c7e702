//! Outputs and inputs at the edge of the solver: the output folder (summary.json, series.csv),
//! PNG figures (the run plots drawn from a series.csv: [`run_plots`]), the live stream sinks
//! ([`sinks`]: zenoh, the MCAP recording; later ROS 2 and the rerun recording) and the replay of
//! a recorded run ([`replay`]).

pub mod bed;
pub mod live;
pub mod output;
pub mod plot;
pub mod replay;
pub mod run_plots;
pub mod sinks;

pub use output::{OutputDir, OutputError, SeriesWriter, Summary};
