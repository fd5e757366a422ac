//! The 16-byte attachment every MineLoop publisher puts on its samples: the
//! tick and the simulation time, so a recorder can stamp any message with
//! simulation time without decoding it.

/// Tick and simulation time of a sample, sent as a Zenoh attachment.
///
/// Layout: `tick` as u64 little-endian, then `sim_time_ns` as u64 little-endian.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Attachment {
    /// Simulation tick the sample belongs to.
    pub tick: u64,
    /// Simulation time of the sample in nanoseconds since episode start.
    pub sim_time_ns: u64,
}

/// An attachment that is not the 16 bytes MineLoop expects.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("attachment is {0} bytes, expected 16 (u64 tick, u64 sim_time_ns, little-endian)")]
pub struct AttachmentError(pub usize);

impl Attachment {
    /// Encoded size in bytes.
    pub const LEN: usize = 16;

    /// Encodes the attachment.
    pub fn to_bytes(self) -> [u8; 16] {
        let mut out = [0u8; 16];
        out[..8].copy_from_slice(&self.tick.to_le_bytes());
        out[8..].copy_from_slice(&self.sim_time_ns.to_le_bytes());
        out
    }

    /// Decodes an attachment; anything but exactly 16 bytes is an error.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, AttachmentError> {
        let arr: [u8; 16] = bytes.try_into().map_err(|_| AttachmentError(bytes.len()))?;
        let mut tick = [0u8; 8];
        let mut time = [0u8; 8];
        tick.copy_from_slice(&arr[..8]);
        time.copy_from_slice(&arr[8..]);
        Ok(Self {
            tick: u64::from_le_bytes(tick),
            sim_time_ns: u64::from_le_bytes(time),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_length_check() {
        let a = Attachment {
            tick: 42,
            sim_time_ns: 4_200_000_000,
        };
        assert_eq!(Attachment::from_bytes(&a.to_bytes()), Ok(a));
        assert_eq!(Attachment::from_bytes(&[0u8; 15]), Err(AttachmentError(15)));
        assert_eq!(Attachment::from_bytes(&[0u8; 17]), Err(AttachmentError(17)));
    }

    #[test]
    fn layout_is_little_endian_tick_first() {
        let bytes = Attachment {
            tick: 1,
            sim_time_ns: 2,
        }
        .to_bytes();
        assert_eq!(bytes[0], 1);
        assert_eq!(bytes[8], 2);
    }
}
