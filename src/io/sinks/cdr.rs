//! CDR encodings of the payloads the stream sinks publish (OMG CDR / XCDR1, little endian: the
//! ROS 2 wire format, so one decoder serves zenoh and DDS peers).
//!
//! Every payload opens with the 4-byte encapsulation header `00 01 00 00` (CDR_LE, options 0).
//! Alignment is relative to the first byte after that header: a `u32` starts at a multiple of 4,
//! an `f64`/`u64` at a multiple of 8; padding bytes are zero. A string is a `u32` length that
//! counts the terminating NUL, the UTF-8 bytes, then the NUL. A sequence is a `u32` element count,
//! then the elements.
//!
//! | payload | ROS 2 type | bytes after the header |
//! | --- | --- | --- |
//! | [`float64`] | `std_msgs/msg/Float64` | `f64` at offset 0 (12 bytes in all) |
//! | [`string`] | `std_msgs/msg/String` | `u32` length incl. NUL, bytes, NUL |
//! | [`status`] | none (a struct `float64 sim_time_s, uint64 step, float64 wall_time_s, float64 real_time_factor`) | `f64`, `u64`, `f64`, `f64` at offsets 0, 8, 16, 24 (36 bytes in all) |
//! | [`status_with_input`] | none (the same struct + `float64 input_lag_s, float64 input_wall_lag_s`) | as `status`, then `f64`, `f64` at 32, 40 (52 bytes) |
//! | [`point_cloud2`] | `sensor_msgs/msg/PointCloud2` | see the function |

use super::ParticleStates;

/// The encapsulation header: CDR, little endian, no options.
pub const HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// `sensor_msgs/msg/PointField` datatype codes used here.
pub const POINT_FIELD_UINT32: u8 = 6;
pub const POINT_FIELD_FLOAT32: u8 = 7;

/// The fields of a particle point, in order, each 4 bytes: `(name, datatype)`.
pub const PARTICLE_FIELDS: [(&str, u8); 9] = [
    ("x", POINT_FIELD_FLOAT32),
    ("y", POINT_FIELD_FLOAT32),
    ("z", POINT_FIELD_FLOAT32),
    ("vx", POINT_FIELD_FLOAT32),
    ("vy", POINT_FIELD_FLOAT32),
    ("vz", POINT_FIELD_FLOAT32),
    ("diameter", POINT_FIELD_FLOAT32),
    ("speed", POINT_FIELD_FLOAT32),
    ("id", POINT_FIELD_UINT32),
];

/// Bytes per particle point (9 fields of 4 bytes).
pub const PARTICLE_POINT_STEP: u32 = 36;

/// The `frame_id` of the particle clouds: the device frame of the case (m; pipe axis +y,
/// gravity -z, DESIGN.md §5).
pub const DEVICE_FRAME_ID: &str = "device";

/// A little-endian CDR writer that keeps the alignment relative to the end of the header.
struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    fn with_capacity(n: usize) -> Self {
        let mut buf = Vec::with_capacity(n + HEADER.len());
        buf.extend_from_slice(&HEADER);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        let offset = self.buf.len() - HEADER.len();
        let pad = (n - offset % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    fn string(&mut self, s: &str) {
        // Length counts the NUL. A string longer than u32::MAX cannot be built by this crate.
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// `std_msgs/msg/Float64`: `00 01 00 00` then the value as a little-endian `f64`.
pub fn float64(value: f64) -> Vec<u8> {
    let mut w = Writer::with_capacity(8);
    w.f64(value);
    w.finish()
}

/// `std_msgs/msg/String`: `00 01 00 00`, `u32` length including the NUL, the UTF-8 bytes, NUL.
pub fn string(text: &str) -> Vec<u8> {
    let mut w = Writer::with_capacity(text.len() + 5);
    w.string(text);
    w.finish()
}

/// The `status` payload: `00 01 00 00`, then `sim_time_s: f64`, `step: u64`, `wall_time_s: f64`,
/// `real_time_factor: f64` (simulated seconds per wall second), all little endian, at offsets 0,
/// 8, 16 and 24 after the header: the CDR of a struct with those four fields.
pub fn status(sim_time_s: f64, step: u64, wall_time_s: f64, real_time_factor: f64) -> Vec<u8> {
    let mut w = Writer::with_capacity(32);
    w.f64(sim_time_s);
    w.u64(step);
    w.f64(wall_time_s);
    w.f64(real_time_factor);
    w.finish()
}

/// The `status` payload of a run with a live input: [`status`], then `input_lag_s: f64` and
/// `input_wall_lag_s: f64` at offsets 32 and 40 (52 bytes in all; `io::live` defines both).
pub fn status_with_input(sim_time_s: f64, step: u64, wall_time_s: f64, real_time_factor: f64, lag: super::InputLag) -> Vec<u8> {
    let mut w = Writer::with_capacity(48);
    w.f64(sim_time_s);
    w.u64(step);
    w.f64(wall_time_s);
    w.f64(real_time_factor);
    w.f64(lag.lag_s);
    w.f64(lag.wall_lag_s);
    w.finish()
}

/// `sensor_msgs/msg/PointCloud2` of the particles, one unordered row (`height` 1, `width` n):
///
/// - `header`: `stamp` = the simulated time (`int32 sec`, `uint32 nanosec`), `frame_id` =
///   [`DEVICE_FRAME_ID`];
/// - `fields`: x, y, z (m), vx, vy, vz (m/s), diameter (m), speed (|v|, m/s) as FLOAT32 (7) and id
///   as UINT32 (6), at offsets 0, 4, ..., 32, count 1 each ([`PARTICLE_FIELDS`]);
/// - `is_bigendian` false, `point_step` 36, `row_step` 36 n, `data` the points, `is_dense` true.
///
/// Ids are assigned from 0 upwards, so they fit a u32 (a run would need 4e9 particles to wrap).
pub fn point_cloud2(particles: &ParticleStates, time_s: f64) -> Vec<u8> {
    let n = particles.len();
    let mut w = Writer::with_capacity(256 + n * PARTICLE_POINT_STEP as usize);
    // builtin_interfaces/Time, floor-rounded: sec = floor(t), nanosec in [0, 1e9).
    let sec = time_s.floor();
    let nanosec = (((time_s - sec) * 1e9).round() as u32).min(999_999_999);
    w.i32(sec as i32);
    w.u32(nanosec);
    w.string(DEVICE_FRAME_ID);
    w.u32(1); // height
    w.u32(n as u32); // width
    w.u32(PARTICLE_FIELDS.len() as u32);
    for (i, (name, datatype)) in PARTICLE_FIELDS.iter().enumerate() {
        w.string(name);
        w.u32(4 * i as u32); // offset
        w.u8(*datatype);
        w.u32(1); // count
    }
    w.u8(0); // is_bigendian
    w.u32(PARTICLE_POINT_STEP);
    w.u32(PARTICLE_POINT_STEP * n as u32); // row_step
    w.u32(PARTICLE_POINT_STEP * n as u32); // data length
    for i in 0..n {
        let p = particles.position[i];
        let v = particles.velocity[i];
        for value in [p.x, p.y, p.z, v.x, v.y, v.z, particles.diameter_m[i], v.norm()] {
            w.buf.extend_from_slice(&(value as f32).to_le_bytes());
        }
        w.buf.extend_from_slice(&(particles.id[i] as u32).to_le_bytes());
    }
    w.u8(1); // is_dense
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn float64_is_header_then_little_endian_value() {
        let b = float64(1.5);
        assert_eq!(b.len(), 12);
        assert_eq!(&b[..4], &HEADER);
        assert_eq!(f64::from_le_bytes(b[4..12].try_into().unwrap()), 1.5);
    }

    #[test]
    fn string_counts_the_nul() {
        assert_eq!(string("ab"), vec![0, 1, 0, 0, 3, 0, 0, 0, b'a', b'b', 0]);
    }

    #[test]
    fn status_fields_sit_at_eight_byte_offsets() {
        let b = status(0.25, 7, 2.0, 0.125);
        assert_eq!(b.len(), 36);
        assert_eq!(u64::from_le_bytes(b[12..20].try_into().unwrap()), 7);
        assert_eq!(f64::from_le_bytes(b[28..36].try_into().unwrap()), 0.125);
    }
}
