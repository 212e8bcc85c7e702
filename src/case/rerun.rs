//! `[output.rerun]`: the rerun recording of a run (DESIGN.md §6), written by
//! [`crate::io::sinks::rerun`].

use serde::{Deserialize, Serialize};

use super::problems::{Problems, join};

/// `[output.rerun]`: the rerun recording `run.rrd` in the output folder, and optionally the same
/// data live to a running rerun viewer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RerunConfig {
    /// Write `run.rrd` (never drops a frame). Default false.
    pub enabled: bool,
    /// Carrier positions are recorded at most once per this interval of simulated time, s; the
    /// scalars and events go into every frame (every `output.interval_s`). Default 1e-3.
    pub particle_interval_s: f64,
    /// Edge of the marching-tetrahedra grid of the device surface mesh (the one of
    /// `dpisim geometry --stl`), mm. Default 0.5 (the test rig: 157 000 triangles).
    pub mesh_resolution_mm: f64,
    /// Carrier speed at the top of the colour map, m/s (speeds above are clamped). Default 5.
    pub color_speed_max_m_s: f64,
    /// A running rerun viewer to stream to as well, `HOST:PORT` (the viewer's gRPC port, 9876 by
    /// default: `rerun` started with no arguments listens there); empty = no live stream. The
    /// live stream is a visual stream: it drops frames rather than slow the run. Default "".
    pub connect: String,
}

impl Default for RerunConfig {
    fn default() -> Self {
        Self { enabled: false, particle_interval_s: 1e-3, mesh_resolution_mm: 0.5, color_speed_max_m_s: 5.0, connect: String::new() }
    }
}

impl RerunConfig {
    pub fn validate(&self, at: &str, p: &mut Problems) {
        p.positive(at, "particle_interval_s", self.particle_interval_s);
        p.positive(at, "mesh_resolution_mm", self.mesh_resolution_mm);
        p.positive(at, "color_speed_max_m_s", self.color_speed_max_m_s);
        if !self.connect.is_empty() && parse_host_port(&self.connect).is_none() {
            p.push(join(at, "connect"), "HOST:PORT with a port in 1..=65535 (e.g. \"127.0.0.1:9876\"), or \"\"", format!("\"{}\"", self.connect));
        }
    }
}

/// `HOST:PORT` split into its parts: a host without spaces, '/' or '@' and a port in 1..=65535
/// (an IPv6 host in brackets, `[::1]:9876`).
pub fn parse_host_port(s: &str) -> Option<(&str, u16)> {
    let (host, port) = s.rsplit_once(':')?;
    let port: u16 = port.parse().ok().filter(|p| *p > 0)?;
    let bare = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')).unwrap_or(host);
    let ok = !bare.is_empty() && !bare.chars().any(|c| c.is_whitespace() || matches!(c, '/' | '@' | '[' | ']' | '?' | '#'));
    ok.then_some((host, port))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_port_accepts_addresses_and_refuses_the_rest() {
        assert_eq!(parse_host_port("127.0.0.1:9876"), Some(("127.0.0.1", 9876)));
        assert_eq!(parse_host_port("localhost:1"), Some(("localhost", 1)));
        assert_eq!(parse_host_port("[::1]:9876"), Some(("[::1]", 9876)));
        for bad in ["", "127.0.0.1", "127.0.0.1:0", "127.0.0.1:65536", ":9876", "a b:1", "http://x:1", "host:port"] {
            assert_eq!(parse_host_port(bad), None, "{bad:?}");
        }
    }
}
