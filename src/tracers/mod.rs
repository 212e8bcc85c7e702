//! Fine API particles: one-way Lagrangian tracers with stochastic turbulent dispersion and
//! hard-sphere wall rebound. Not implemented yet; needs the fluid stage.
