//! Fluid <-> particle exchange: drag, lift, pressure-gradient forces, void fraction, smoothing;
//! 1-way / 4-way. Not implemented yet; needs the fluid and DEM stages.
