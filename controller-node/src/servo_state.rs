//! The servo's ticks for the supervisor node (`[controller.servo] supervision = "remote"`).
//!
//! The supervisor node (thesis Fig. 7.3) runs the attribute extractor, the evaluator, MRAFC and
//! the selector on the servo's response history, fed over the network. After every tick at
//! which the servo ran and sent its input, the node keeps the tick (per channel `r`, `y`, `y_m`,
//! the gains in force, MRFC engaged) in a window of the last [`ServoStateWindow::window`]
//! ticks; every [`ServoStateWindow::stride`] ticks it encodes the window as one
//! [`ServoState`] for the supervisor node. Each tick therefore travels in `window / stride`
//! datagrams: at 200 Hz the datagram rate is halved or better, and one lost datagram loses no
//! tick. The window holds as many ticks as one packet can carry, at most
//! [`MAX_WINDOW`].
//!
//! The window and the outgoing message are sized once at construction, so the tick path
//! allocates nothing here.

use ncs_control::law::SupervisionTick;
use ncs_protocol::wire::{HEADER_LEN, MAX_PACKET_LEN, TAG_LEN};
use ncs_protocol::{Message, ServoChannel, ServoState, ServoTick};

/// The most ticks one datagram carries.
pub const MAX_WINDOW: usize = 8;
/// Sends per tick's window: each tick is in this many datagrams (when the window is full size).
pub const COPIES: usize = 4;

/// Encoded size bounds: a tick's `k` and channel count, and one channel (`r`, `y`, `y_m`, the
/// gains, MRFC).
const TICK_BYTES: usize = 10 + 1;
const CHANNEL_BYTES: usize = 8 + 8 + 9 + 24 + 1;

/// The servo ticks waiting to be sent. See the module docs.
#[derive(Debug)]
pub struct ServoStateWindow {
    ring: Vec<ServoTick>,
    /// Oldest entry of the ring.
    head: usize,
    len: usize,
    stride: usize,
    since_sent: usize,
    outgoing: Message,
}

impl ServoStateWindow {
    /// A window for `channels` servo channels.
    pub fn new(channels: usize) -> Self {
        let room = MAX_PACKET_LEN - HEADER_LEN - TAG_LEN - 1;
        let window = (room / (TICK_BYTES + channels * CHANNEL_BYTES)).clamp(1, MAX_WINDOW);
        let stride = window.div_ceil(COPIES).max(1);
        let blank = || ServoTick {
            k: 0,
            channels: vec![
                ServoChannel {
                    r: 0.0,
                    y: 0.0,
                    y_m: None,
                    gains: [0.0; 3],
                    mrfc: false,
                };
                channels
            ],
        };
        ServoStateWindow {
            ring: (0..window).map(|_| blank()).collect(),
            head: 0,
            len: 0,
            stride,
            since_sent: 0,
            outgoing: Message::ServoState(ServoState {
                ticks: (0..window).map(|_| blank()).collect(),
            }),
        }
    }

    /// Ticks per datagram.
    pub fn window(&self) -> usize {
        self.ring.len()
    }

    /// Ticks between two datagrams.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Tick `k` of the servo: references `r`, measured outputs `y`, the law's supervision
    /// state.
    pub fn push(&mut self, k: u64, r: &[f64], y: &[f64], supervision: &SupervisionTick) {
        let window = self.ring.len();
        let slot = if self.len < window {
            self.len += 1;
            (self.head + self.len - 1) % window
        } else {
            let slot = self.head;
            self.head = (self.head + 1) % window;
            slot
        };
        let tick = &mut self.ring[slot];
        tick.k = k;
        for (c, channel) in tick.channels.iter_mut().enumerate() {
            *channel = ServoChannel {
                r: r.get(c).copied().unwrap_or(f64::NAN),
                y: y.get(c).copied().unwrap_or(f64::NAN),
                y_m: supervision.model.get(c).copied(),
                gains: supervision.gains.get(c).copied().unwrap_or([f64::NAN; 3]),
                mrfc: supervision.mode.get(c).is_some_and(|&m| m == 1.0),
            };
        }
        self.since_sent += 1;
    }

    /// The message to send now, if one is due: the full window, every `stride` ticks.
    pub fn take_due(&mut self) -> Option<&Message> {
        let window = self.ring.len();
        if self.len < window || self.since_sent < self.stride {
            return None;
        }
        self.since_sent = 0;
        let Message::ServoState(state) = &mut self.outgoing else {
            return None;
        };
        for (i, out) in state.ticks.iter_mut().enumerate() {
            let tick = &self.ring[(self.head + i) % window];
            out.k = tick.k;
            out.channels.copy_from_slice(&tick.channels);
        }
        Some(&self.outgoing)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn supervision(gain: f64) -> SupervisionTick {
        let mut s = SupervisionTick::new(2);
        s.gains = vec![[gain, 0.1, 2.0]; 2];
        s.model = vec![1.0, 2.0];
        s.mode = vec![0.0, 1.0];
        s
    }

    #[test]
    fn every_tick_is_in_several_datagrams_and_the_packet_fits() {
        let mut w = ServoStateWindow::new(2);
        assert_eq!((w.window(), w.stride()), (8, 2));
        let mut sent = Vec::new();
        for k in 0..20u64 {
            w.push(k, &[5.0, -5.0], &[k as f64, 0.0], &supervision(k as f64));
            if let Some(Message::ServoState(s)) = w.take_due() {
                sent.push(s.ticks.iter().map(|t| t.k).collect::<Vec<_>>());
                assert_eq!(s.ticks.last().unwrap().channels[0].y, k as f64);
                assert!(s.ticks[0].channels[1].mrfc && !s.ticks[0].channels[0].mrfc);
                let mut buf = [0u8; ncs_protocol::BUFFER_LEN];
                let key = ncs_protocol::Key::from_bytes([7; 32]);
                let config = ncs_protocol::CodecConfig::new(3, 1).with_key(key);
                let mut codec = ncs_protocol::Codec::new(config);
                let message = Message::ServoState(s.clone());
                codec
                    .encode_to(
                        &message,
                        1,
                        ncs_protocol::time::RefTime::default(),
                        &mut buf,
                    )
                    .unwrap();
            }
        }
        // The first once eight ticks are in, then every second tick.
        assert_eq!(sent[0], (0..8).collect::<Vec<_>>());
        assert_eq!(sent[1], (2..10).collect::<Vec<_>>());
        assert_eq!(sent.len(), 7);
        for k in 6..14u64 {
            assert_eq!(sent.iter().filter(|s| s.contains(&k)).count(), COPIES);
        }
    }

    #[test]
    fn a_wide_servo_sends_every_tick() {
        let w = ServoStateWindow::new(16);
        assert_eq!((w.window(), w.stride()), (1, 1));
    }
}
