//! Carrier particles: soft-sphere DEM (Hertz-Mindlin, rolling friction), walls from the geometry,
//! neighbour search, dose-cup filling, collision statistics (issue "DEM").
