//! The probe datagram.
//!
//! ```text
//! 0       4   5    6        8        16              24                32                40
//! +-------+---+----+--------+--------+---------------+-----------------+-----------------+---------
//! | NPRB  | v |kind| target |  seq   | client send ns| reflector rx ns | reflector tx ns | padding
//! +-------+---+----+--------+--------+---------------+-----------------+-----------------+---------
//! ```
//!
//! Big endian; `kind` 0 = probe, 1 = reply. Padding up to the configured size is zero. Parsing
//! never panics; malformed input is a [`WireError`].

/// Bytes before the padding: the smallest probe.
pub const HEADER_LEN: usize = 40;
const MAGIC: [u8; 4] = *b"NPRB";
const VERSION: u8 = 1;

/// Probe or reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Prober to reflector.
    Probe,
    /// Reflector to prober.
    Reply,
}

/// A probe's fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProbePacket {
    /// Probe or reply.
    pub kind: Kind,
    /// Which of the prober's targets.
    pub target: u16,
    /// Sequence number within the target.
    pub seq: u64,
    /// Prober's clock when sent.
    pub client_send_ns: i64,
    /// Reflector's clock when received (0 in a probe).
    pub reflector_rx_ns: i64,
    /// Reflector's clock when sent back (0 in a probe).
    pub reflector_tx_ns: i64,
}

/// A datagram that is not a probe this prober sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum WireError {
    /// Shorter than [`HEADER_LEN`].
    #[error("shorter than a probe header")]
    Truncated,
    /// No `NPRB` magic.
    #[error("not a netprobe datagram")]
    BadMagic,
    /// Another version.
    #[error("netprobe version {0} not supported")]
    BadVersion(u8),
    /// Kind neither probe nor reply.
    #[error("unknown probe kind {0}")]
    BadKind(u8),
    /// A probe where a reply was expected.
    #[error("a probe, not a reply")]
    NotAReply,
    /// A reply to a probe this session did not send.
    #[error("reply to an unknown probe")]
    UnknownProbe,
}

fn i64_at(b: &[u8], at: usize) -> i64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    i64::from_be_bytes(a)
}

impl ProbePacket {
    /// Writes the probe, padded with zeros to `size` (at least [`HEADER_LEN`]), into `out`.
    pub fn emit(&self, size: usize, out: &mut Vec<u8>) {
        out.clear();
        out.extend_from_slice(&MAGIC);
        out.push(VERSION);
        out.push(match self.kind {
            Kind::Probe => 0,
            Kind::Reply => 1,
        });
        out.extend_from_slice(&self.target.to_be_bytes());
        out.extend_from_slice(&self.seq.to_be_bytes());
        out.extend_from_slice(&self.client_send_ns.to_be_bytes());
        out.extend_from_slice(&self.reflector_rx_ns.to_be_bytes());
        out.extend_from_slice(&self.reflector_tx_ns.to_be_bytes());
        out.resize(size.max(HEADER_LEN), 0);
    }

    /// Reads the fields of a datagram.
    pub fn parse(b: &[u8]) -> Result<ProbePacket, WireError> {
        if b.len() < HEADER_LEN {
            return Err(WireError::Truncated);
        }
        if b[..4] != MAGIC {
            return Err(WireError::BadMagic);
        }
        if b[4] != VERSION {
            return Err(WireError::BadVersion(b[4]));
        }
        let kind = match b[5] {
            0 => Kind::Probe,
            1 => Kind::Reply,
            k => return Err(WireError::BadKind(k)),
        };
        Ok(ProbePacket {
            kind,
            target: u16::from_be_bytes([b[6], b[7]]),
            seq: i64_at(b, 8) as u64,
            client_send_ns: i64_at(b, 16),
            reflector_rx_ns: i64_at(b, 24),
            reflector_tx_ns: i64_at(b, 32),
        })
    }
}

/// The reflector's work: turns a probe into its reply in place, stamping when it was received
/// and when it is sent (both on the reflector's clock). The size is kept.
pub fn reflect(datagram: &mut [u8], rx_ns: i64, tx_ns: i64) -> Result<(), WireError> {
    let packet = ProbePacket::parse(datagram)?;
    if packet.kind != Kind::Probe {
        return Err(WireError::BadKind(1));
    }
    datagram[5] = 1;
    datagram[24..32].copy_from_slice(&rx_ns.to_be_bytes());
    datagram[32..40].copy_from_slice(&tx_ns.to_be_bytes());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_reflection() {
        let p = ProbePacket {
            kind: Kind::Probe,
            target: 3,
            seq: 42,
            client_send_ns: -5,
            reflector_rx_ns: 0,
            reflector_tx_ns: 0,
        };
        let mut d = Vec::new();
        p.emit(100, &mut d);
        assert_eq!(d.len(), 100);
        assert_eq!(ProbePacket::parse(&d), Ok(p));
        reflect(&mut d, 7, 9).unwrap();
        let r = ProbePacket::parse(&d).unwrap();
        assert_eq!(
            (r.kind, r.reflector_rx_ns, r.reflector_tx_ns, r.seq),
            (Kind::Reply, 7, 9, 42)
        );
        // A reply is not reflected again (a loop between two reflectors would never end).
        assert_eq!(reflect(&mut d, 1, 2), Err(WireError::BadKind(1)));
    }

    #[test]
    fn malformed_input_is_an_error() {
        let mut d = Vec::new();
        ProbePacket {
            kind: Kind::Reply,
            target: 0,
            seq: 0,
            client_send_ns: 0,
            reflector_rx_ns: 0,
            reflector_tx_ns: 0,
        }
        .emit(HEADER_LEN, &mut d);
        for n in 0..HEADER_LEN {
            assert_eq!(ProbePacket::parse(&d[..n]), Err(WireError::Truncated));
        }
        let mut bad = d.clone();
        bad[0] = 0;
        assert_eq!(ProbePacket::parse(&bad), Err(WireError::BadMagic));
        let mut bad = d.clone();
        bad[4] = 2;
        assert_eq!(ProbePacket::parse(&bad), Err(WireError::BadVersion(2)));
        let mut bad = d;
        bad[5] = 7;
        assert_eq!(ProbePacket::parse(&bad), Err(WireError::BadKind(7)));
    }
}
