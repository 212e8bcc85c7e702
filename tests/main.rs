//! The one integration-test binary (each extra binary would relink the whole dependency tree).

mod cli;
mod dem;
mod fluid;
mod geometry;
mod output;
mod profile;
mod rig_flow;
