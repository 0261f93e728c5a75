//! `ServoState`: the servo's recent ticks, controller to the supervisor node.
//!
//! The thesis ran its supervisory modules (the attribute extractor, the performance evaluator,
//! MRAFC, the selector) as remote clients of the control server, fed over UDP (thesis Fig.
//! 7.3). The controller running the strategy `servo` with `supervision = "remote"` sends them
//! what they need, per tick `k` and channel: the reference, the measured output, the reference
//! model's output, the gains in force and whether MRFC is engaged.
//!
//! The servo runs at 200 Hz, and the supervisor fills a lost tick with the previous one but
//! skips a step whose window lost more than its `max-gap` in a row. So a datagram carries the
//! servo's last few ticks (a sliding window, at most [`MAX_SERVO_TICKS`]) and is sent every few
//! ticks: each tick travels in several datagrams, and a run of lost ticks needs a longer run of
//! lost datagrams. The receiver takes each tick once.
//!
//! It moves no plant by itself, but what the supervisor decides from it does, so it travels in
//! the run's authenticated envelope, bound to the supervisor node.

use serde::Serialize;

use super::limits::MAX_OUTPUTS;
use crate::error::{DecodeError, EncodeError};
use crate::wire::body::{check_finite, check_len};
use crate::wire::{BodyReader, MessageKind, emit_body};

/// Most ticks in one [`ServoState`].
pub const MAX_SERVO_TICKS: usize = 16;

/// One channel of a servo tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ServoChannel {
    /// The reference `r(k)`.
    pub r: f64,
    /// The measured output `y(k)` the servo used.
    pub y: f64,
    /// The reference model's output `y_m(k)`, when the controller runs one.
    pub y_m: Option<f64>,
    /// The gains in force at the tick, `[K_P, K_I, K_D]`.
    pub gains: [f64; 3],
    /// Whether MRFC was engaged at the tick.
    pub mrfc: bool,
}

/// One servo tick: every channel at tick `k`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ServoTick {
    /// The tick.
    pub k: u64,
    /// One entry per channel, 1 to [`MAX_OUTPUTS`].
    pub channels: Vec<ServoChannel>,
}

/// The servo's recent ticks.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ServoState {
    /// Ticks in increasing order of `k`, 1 to [`MAX_SERVO_TICKS`].
    pub ticks: Vec<ServoTick>,
}

/// Body layout: postcard of this struct (the same fields, borrowed).
#[derive(Serialize)]
struct Wire<'a> {
    ticks: &'a [ServoTick],
}

impl ServoState {
    pub(crate) fn emit_body(&self, out: &mut [u8], overhead: usize) -> Result<usize, EncodeError> {
        if self.ticks.is_empty() {
            return Err(EncodeError::InvalidField { field: "ticks" });
        }
        check_len("ticks", self.ticks.len(), MAX_SERVO_TICKS)?;
        let channels = self.ticks[0].channels.len();
        for (i, tick) in self.ticks.iter().enumerate() {
            if tick.channels.is_empty() || tick.channels.len() != channels {
                return Err(EncodeError::InvalidField { field: "channels" });
            }
            if i > 0 && tick.k <= self.ticks[i - 1].k {
                return Err(EncodeError::InvalidField { field: "k" });
            }
            check_len("channels", tick.channels.len(), MAX_OUTPUTS)?;
            for c in &tick.channels {
                check_finite("r", &[c.r])?;
                check_finite("y", &[c.y])?;
                check_finite("y_m", c.y_m.as_slice())?;
                check_finite("gains", &c.gains)?;
            }
        }
        emit_body(
            MessageKind::ServoState,
            &Wire { ticks: &self.ticks },
            out,
            overhead,
        )
    }

    pub(crate) fn parse_body(r: &mut BodyReader<'_>) -> Result<ServoState, DecodeError> {
        let n = r.len("ticks", MAX_SERVO_TICKS)?;
        if n == 0 {
            return Err(DecodeError::InvalidField { field: "ticks" });
        }
        let mut ticks: Vec<ServoTick> = Vec::with_capacity(n);
        for _ in 0..n {
            let k: u64 = r.take("k")?;
            if ticks.last().is_some_and(|last| k <= last.k) {
                return Err(DecodeError::InvalidField { field: "k" });
            }
            let m = r.len("channels", MAX_OUTPUTS)?;
            if m == 0 || ticks.first().is_some_and(|first| first.channels.len() != m) {
                return Err(DecodeError::InvalidField { field: "channels" });
            }
            let mut channels = Vec::with_capacity(m);
            for _ in 0..m {
                let values: (f64, f64, Option<f64>, [f64; 3], bool) = (
                    r.take("r")?,
                    r.take("y")?,
                    r.take("y_m")?,
                    r.take("gains")?,
                    r.take("mrfc")?,
                );
                let (rr, y, y_m, gains, mrfc) = values;
                let checked = [("r", 0, rr), ("y", 0, y)]
                    .into_iter()
                    .chain(y_m.map(|v| ("y_m", 0, v)))
                    .chain(gains.iter().enumerate().map(|(i, &g)| ("gains", i, g)));
                for (field, index, v) in checked {
                    if !v.is_finite() {
                        return Err(DecodeError::NonFinite { field, index });
                    }
                }
                channels.push(ServoChannel {
                    r: rr,
                    y,
                    y_m,
                    gains,
                    mrfc,
                });
            }
            ticks.push(ServoTick { k, channels });
        }
        Ok(ServoState { ticks })
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;
    use crate::messages::Message;
    use crate::time::RefTime;

    #[derive(Deserialize, Debug, PartialEq)]
    struct PlainChannel {
        r: f64,
        y: f64,
        y_m: Option<f64>,
        gains: [f64; 3],
        mrfc: bool,
    }

    #[derive(Deserialize, Debug, PartialEq)]
    struct PlainTick {
        k: u64,
        channels: Vec<PlainChannel>,
    }

    fn channel(y: f64) -> ServoChannel {
        ServoChannel {
            r: 5.0,
            y,
            y_m: Some(y + 0.25),
            gains: [4.3, 0.077, 2.2],
            mrfc: y > 1.0,
        }
    }

    fn state(ticks: u64, channels: usize) -> ServoState {
        ServoState {
            ticks: (0..ticks)
                .map(|i| ServoTick {
                    k: 1000 + i,
                    channels: (0..channels).map(|c| channel(c as f64 + 0.5)).collect(),
                })
                .collect(),
        }
    }

    fn parse(body: &[u8]) -> Result<Message, DecodeError> {
        Message::parse_body(MessageKind::ServoState, body, RefTime::default())
    }

    #[test]
    fn round_trips_and_plain_postcard_agrees() {
        let mut buf = [0u8; 1500];
        let mut s = state(8, 2);
        s.ticks[3].channels[1].y_m = None;
        let n = s.emit_body(&mut buf, 41).unwrap();
        let plain: Vec<PlainTick> = postcard::from_bytes(&buf[..n]).unwrap();
        assert_eq!(plain.len(), 8);
        assert_eq!(plain[3].channels[1].y_m, None);
        assert_eq!(plain[0].k, 1000);
        assert_eq!(plain[0].channels[1].gains, [4.3, 0.077, 2.2]);
        assert!(plain[0].channels[1].mrfc && !plain[0].channels[0].mrfc);
        assert_eq!(parse(&buf[..n]), Ok(Message::ServoState(s)));
    }

    #[test]
    fn eight_ticks_of_two_channels_fit_one_packet() {
        let mut buf = [0u8; 2048];
        let n = state(8, 2).emit_body(&mut buf, 41).unwrap();
        assert!(n + 41 <= crate::wire::MAX_PACKET_LEN, "{n}");
    }

    #[test]
    fn the_encoder_and_the_decoder_refuse_malformed_states() {
        let mut buf = [0u8; 4096];
        let refused = |s: &ServoState| s.emit_body(&mut buf.clone(), 41).unwrap_err();
        assert_eq!(
            refused(&ServoState { ticks: Vec::new() }),
            EncodeError::InvalidField { field: "ticks" }
        );
        let mut s = state(2, 1);
        s.ticks[1].k = s.ticks[0].k;
        assert_eq!(refused(&s), EncodeError::InvalidField { field: "k" });
        let mut s = state(2, 2);
        s.ticks[1].channels.pop();
        assert_eq!(refused(&s), EncodeError::InvalidField { field: "channels" });
        let mut s = state(1, 1);
        s.ticks[0].channels[0].gains[2] = f64::INFINITY;
        assert!(matches!(refused(&s), EncodeError::NonFinite { .. }));
        assert!(matches!(
            refused(&state(MAX_SERVO_TICKS as u64 + 1, 1)),
            EncodeError::TooLong { .. }
        ));
        // The decoder: an empty list, ticks out of order, a NaN.
        assert_eq!(
            parse(&[0]),
            Err(DecodeError::InvalidField { field: "ticks" })
        );
        let n = state(2, 1).emit_body(&mut buf, 41).unwrap();
        let mut body = buf[..n].to_vec();
        // The second tick's k (1001, a two-byte varint) right after the first tick's 51 bytes:
        // count, k (2), channel count, r, y, Some y_m (9), gains (24), mrfc.
        let second_k = 1 + 2 + 1 + 8 + 8 + 9 + 24 + 1;
        assert_eq!(&body[second_k..second_k + 2], &[0xE9, 0x07]);
        body[second_k] = 0xE8;
        assert_eq!(parse(&body), Err(DecodeError::InvalidField { field: "k" }));
        let mut body = buf[..n].to_vec();
        body[4..12].copy_from_slice(&f64::NAN.to_le_bytes());
        assert!(matches!(parse(&body), Err(DecodeError::NonFinite { .. })));
    }
}
