//! The one integration-test binary (each extra binary would relink the whole dependency tree).

// Checkpoints and `dpisim run --resume`: bitwise the uninterrupted run.
mod checkpoint;
mod cli;
mod common;
// Coupled CFD-DEM runs: thread independence, the dose protector, one-way vs four-way, the stop.
mod coupled;
mod dem;
mod dem_scene;
mod fluid;
mod fluid_scene;
// The MCAP recording read by the Python mcap packages, and `dpisim replay` to a zenoh peer.
#[cfg(feature = "zenoh")]
mod mcap_replay;
mod geometry;
mod output;
// Fluid probes (probes.csv, probe_spectra.csv) and the VTK sections.
mod probes;
mod profile;
// The paper's eq. (1) relaxation fit and `dpisim fit-relaxation`.
mod relaxation;
mod rig_flow;
// Real peers (a Python eclipse-zenoh subscriber); needs the `zenoh` feature (on by default).
#[cfg(feature = "zenoh")]
mod stream;
// Live input, `dpisim feed`, control (a Python eclipse-zenoh bench); needs the `zenoh` feature.
#[cfg(feature = "zenoh")]
mod live;
// ROS 2 over DDS with a real peer (a Python cyclonedds process); needs the `ros2` feature (on by default).
#[cfg(feature = "ros2")]
mod ros2;
// The rerun recording read back by rerun-sdk (Python) and the rerun CLI; needs the `rerun` feature.
#[cfg(feature = "rerun")]
mod rerun;
