//! Unit conversions at the I/O edge. Inside the module everything is SI (s, Pa, m^3/s); case
//! files, CSV files and printed tables use the units of the field (L/min, kPa, L), named in the key.

/// Litres per minute in one cubic metre per second: 1 m^3/s = 1000 L / (1/60 min) = 60 000 L/min.
pub const LPM_PER_M3_S: f64 = 60_000.0;

/// L/min -> m^3/s.
pub fn lpm_to_m3_s(flow_rate_lpm: f64) -> f64 {
    flow_rate_lpm / LPM_PER_M3_S
}

/// m^3/s -> L/min.
pub fn m3_s_to_lpm(flow_rate_m3_s: f64) -> f64 {
    flow_rate_m3_s * LPM_PER_M3_S
}

/// kPa -> Pa.
pub fn kpa_to_pa(pressure_kpa: f64) -> f64 {
    pressure_kpa * 1000.0
}

/// Pa -> kPa.
pub fn pa_to_kpa(pressure_pa: f64) -> f64 {
    pressure_pa / 1000.0
}

/// L -> m^3.
pub fn l_to_m3(volume_l: f64) -> f64 {
    volume_l / 1000.0
}

/// m^3 -> L.
pub fn m3_to_l(volume_m3: f64) -> f64 {
    volume_m3 * 1000.0
}
