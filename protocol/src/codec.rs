//! Encode/decode entry points: one pair for every message on the wire.

use prost::Message;

/// A payload that is not a valid encoding of the expected message.
#[derive(Debug, thiserror::Error)]
#[error("malformed {message} payload ({len} bytes): {source}")]
pub struct DecodeError {
    /// Full protobuf name of the expected message.
    pub message: String,
    /// Length of the rejected payload.
    pub len: usize,
    #[source]
    source: prost::DecodeError,
}

/// Encodes a message to its protobuf bytes.
pub fn encode<M: Message>(msg: &M) -> Vec<u8> {
    msg.encode_to_vec()
}

/// Decodes a message, naming the expected type in the error.
pub fn decode<M: Message + Default + prost::Name>(bytes: &[u8]) -> Result<M, DecodeError> {
    M::decode(bytes).map_err(|source| DecodeError {
        message: M::full_name(),
        len: bytes.len(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::v1::Control;

    #[test]
    fn control_round_trips() {
        let c = Control {
            tick: 7,
            steer: -0.25,
            throttle: 0.5,
            brake: 0.0,
            reverse: false,
            source: "test".into(),
        };
        let back: Control = decode(&encode(&c)).expect("decodes");
        assert_eq!(back, c);
    }

    #[test]
    fn truncated_control_is_an_error_naming_the_type() {
        let c = Control {
            tick: 7,
            steer: 0.1,
            ..Default::default()
        };
        let bytes = encode(&c);
        let err = decode::<Control>(&bytes[..bytes.len() - 3]).expect_err("truncated");
        assert!(err.to_string().contains("mineloop.v1.Control"), "{err}");
    }

    /// Pins the wire format of `Control`: changing a field number or type
    /// breaks every policy written against `mineloop.v1`.
    #[test]
    fn control_wire_bytes_are_pinned() {
        let c = Control {
            tick: 3,
            steer: 0.5,
            throttle: 0.0,
            brake: 0.0,
            reverse: true,
            source: String::new(),
        };
        let expected: &[u8] = &[
            0x08, 0x03, // tick = 3
            0x11, 0, 0, 0, 0, 0, 0, 0xe0, 0x3f, // steer = 0.5 (double)
            0x28, 0x01, // reverse = true
        ];
        assert_eq!(encode(&c), expected);
        assert_eq!(crate::WIRE_VERSION, 1);
    }
}
