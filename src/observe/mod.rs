//! Diagnostics: outlet crossings, emitted mass, mass flow, pressure drop, flow rate, collision
//! statistics, the paper's eq. (3) averages, probes and spectra. Filled as the solver stages land.
