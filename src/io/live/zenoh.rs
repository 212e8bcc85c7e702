//! The zenoh source of a live input, and the sample payload.
//!
//! Payload of one sample (CDR, little endian, as every dpisim payload): the header
//! `00 01 00 00`, then `f64 time_s` (s of simulated time) and `f64 value` (L/min or Pa), 20 bytes
//! in all: the CDR of a struct `{ float64 time_s; float64 value; }`. Anything else is delivered
//! to the core as a malformed sample, with its size and header in the description.

use std::sync::mpsc::{Receiver, channel};

use zenoh::Wait;

use super::{LiveError, LiveSample};
use crate::io::sinks::cdr::HEADER;

/// Bytes of one sample payload.
pub const SAMPLE_LEN: usize = 20;

pub fn encode_sample(s: LiveSample) -> Vec<u8> {
    let mut b = Vec::with_capacity(SAMPLE_LEN);
    b.extend_from_slice(&HEADER);
    b.extend_from_slice(&s.time_s.to_le_bytes());
    b.extend_from_slice(&s.value.to_le_bytes());
    b
}

pub fn decode_sample(b: &[u8]) -> Result<LiveSample, String> {
    if b.len() != SAMPLE_LEN {
        return Err(format!("payload of {} bytes, expected {SAMPLE_LEN} (CDR header, f64 time_s, f64 value)", b.len()));
    }
    if b[..4] != HEADER {
        return Err(format!("CDR header {:02x?}, expected {HEADER:02x?} (little endian)", &b[..4]));
    }
    let f = |i: usize| f64::from_le_bytes(b[i..i + 8].try_into().unwrap_or_default());
    Ok(LiveSample { time_s: f(4), value: f(12) })
}

/// Subscribes to `key` on `session`; every sample, decoded, goes into the returned channel (from
/// zenoh's own callback thread). The subscriber lives until the session closes, which also
/// closes the channel.
pub fn subscribe(session: &zenoh::Session, key: &str) -> Result<Receiver<Result<LiveSample, String>>, LiveError> {
    let (tx, rx) = channel();
    session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            // A send fails only once the run has dropped its input: nothing left to tell.
            let _ = tx.send(decode_sample(&sample.payload().to_bytes()));
        })
        .background()
        .wait()
        .map_err(|e| LiveError::Zenoh { what: format!("subscribing to {key}"), why: e.to_string() })?;
    Ok(rx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_payload_round_trips_and_wrong_sizes_are_malformed() {
        let s = LiveSample { time_s: 0.25, value: 61.5 };
        let b = encode_sample(s);
        assert_eq!(b.len(), SAMPLE_LEN);
        assert_eq!(decode_sample(&b), Ok(s));
        assert!(decode_sample(&b[..12]).unwrap_err().contains("12 bytes"));
        let mut big_endian = b.clone();
        big_endian[1] = 0;
        assert!(decode_sample(&big_endian).unwrap_err().contains("header"));
    }
}
