//! The guard's control plane: variable-size requests and replies, `serde` types encoded with
//! `bincode` (standard configuration, with a size limit) and sent as `[u8]` payloads over the
//! `guard/control` request-response service.
//!
//! Decoding is total: any byte string decodes to a value or to a [`ControlError`], never a
//! panic (a proptest shows it), and a message over [`MAX_CONTROL_MESSAGE_BYTES`] is refused
//! before it is decoded.

use serde::{Deserialize, Serialize};

use crate::payload::GuardMode;

/// The largest encoded control message either side accepts, in bytes.
pub const MAX_CONTROL_MESSAGE_BYTES: usize = 4096;

/// A request to the guard.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ControlRequest {
    /// Connect to the policy served under `name`, check its health, then switch to it at a cycle
    /// boundary. A failing candidate leaves the active policy in place.
    ActivatePolicy { name: String },
    /// Use the policy served under `name` as the fallback, or none (minimum-risk manoeuvre).
    SetBackupPolicy { name: Option<String> },
    /// Read the guard's status.
    GetStatus,
    /// Set one run-time parameter (e.g. `plan_b.q_ac`, `estimator`).
    SetParameter { key: String, value: ParamValue },
}

/// A parameter value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ParamValue {
    Float(f64),
    Int(i64),
    Bool(bool),
    Text(String),
}

/// The guard's answer to a [`ControlRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ControlReply {
    /// The request was carried out.
    Done,
    /// Reply to [`ControlRequest::GetStatus`].
    Status(GuardStatus),
    /// The request was refused; nothing changed.
    Refused { reason: String },
}

/// A snapshot of the guard, as returned by [`ControlRequest::GetStatus`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GuardStatus {
    pub active_policy: String,
    pub backup_policy: Option<String>,
    pub mode: GuardMode,
    pub cycles: u64,
    pub fallback_count: u64,
    pub late_plans: u64,
    pub clamped_commands: u64,
    /// The estimator's current local upper bound on computation time, seconds.
    pub tc_estimate_s: f64,
    /// The estimator in use, as its configuration string (e.g. `influence`).
    pub estimator: String,
    /// The active policy's per-query deadline in force, seconds: derived from its measured
    /// answer time (`guard::answer_time`), at most the configured `query_deadline_s`.
    pub query_deadline_s: f64,
    /// The active policy's cycle deadline in force, seconds (at most `cycle_deadline_s`).
    pub cycle_deadline_s: f64,
    /// The learned bound on the active policy's query round trip, seconds; NaN while it is
    /// still warming up (or adaptive deadlines are off): the configured deadlines apply.
    pub answer_bound_s: f64,
}

/// Why a control message could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error("control message of {len} bytes exceeds the limit of {max} bytes")]
    TooLarge { len: usize, max: usize },
    #[error("control message is malformed: {0}")]
    Decode(String),
    #[error("control message has {0} trailing bytes after a complete message")]
    TrailingBytes(usize),
    #[error("control message could not be encoded: {0}")]
    Encode(String),
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_CONTROL_MESSAGE_BYTES>()
}

/// Encodes a control message.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, ControlError> {
    let bytes = bincode::serde::encode_to_vec(msg, config())
        .map_err(|e| ControlError::Encode(e.to_string()))?;
    if bytes.len() > MAX_CONTROL_MESSAGE_BYTES {
        return Err(ControlError::TooLarge {
            len: bytes.len(),
            max: MAX_CONTROL_MESSAGE_BYTES,
        });
    }
    Ok(bytes)
}

/// Decodes a control message; the whole input must be one message.
pub fn decode<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<T, ControlError> {
    if bytes.len() > MAX_CONTROL_MESSAGE_BYTES {
        return Err(ControlError::TooLarge {
            len: bytes.len(),
            max: MAX_CONTROL_MESSAGE_BYTES,
        });
    }
    let (msg, used) = bincode::serde::decode_from_slice(bytes, config())
        .map_err(|e| ControlError::Decode(e.to_string()))?;
    if used != bytes.len() {
        return Err(ControlError::TrailingBytes(bytes.len() - used));
    }
    Ok(msg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample_requests() -> Vec<ControlRequest> {
        vec![
            ControlRequest::ActivatePolicy {
                name: "mlp_b".into(),
            },
            ControlRequest::SetBackupPolicy { name: None },
            ControlRequest::SetBackupPolicy {
                name: Some("pure_pursuit".into()),
            },
            ControlRequest::GetStatus,
            ControlRequest::SetParameter {
                key: "plan_b.q_ac".into(),
                value: ParamValue::Float(5.0),
            },
            ControlRequest::SetParameter {
                key: "estimator".into(),
                value: ParamValue::Text("influence".into()),
            },
        ]
    }

    #[test]
    fn requests_round_trip() {
        for r in sample_requests() {
            let bytes = encode(&r).unwrap();
            assert_eq!(decode::<ControlRequest>(&bytes).unwrap(), r);
        }
    }

    #[test]
    fn replies_round_trip() {
        let status = GuardStatus {
            active_policy: "mlp".into(),
            backup_policy: Some("pp".into()),
            mode: GuardMode::Backup,
            cycles: 12,
            fallback_count: 1,
            late_plans: 3,
            clamped_commands: 0,
            tc_estimate_s: 0.031,
            estimator: "influence".into(),
            query_deadline_s: 0.012,
            cycle_deadline_s: 0.03,
            answer_bound_s: 0.004,
        };
        for r in [
            ControlReply::Done,
            ControlReply::Status(status),
            ControlReply::Refused {
                reason: "no such policy".into(),
            },
        ] {
            let bytes = encode(&r).unwrap();
            assert_eq!(decode::<ControlReply>(&bytes).unwrap(), r);
        }
    }

    #[test]
    fn empty_and_truncated_inputs_are_errors() {
        assert!(decode::<ControlRequest>(&[]).is_err());
        let bytes = encode(&ControlRequest::ActivatePolicy {
            name: "abcdef".into(),
        })
        .unwrap();
        for cut in 0..bytes.len() {
            assert!(
                decode::<ControlRequest>(&bytes[..cut]).is_err(),
                "prefix {cut} decoded"
            );
        }
        let mut long = bytes.clone();
        long.push(0);
        assert!(matches!(
            decode::<ControlRequest>(&long),
            Err(ControlError::TrailingBytes(1))
        ));
    }

    #[test]
    fn oversized_messages_are_refused() {
        let big = ControlRequest::ActivatePolicy {
            name: "x".repeat(MAX_CONTROL_MESSAGE_BYTES),
        };
        assert!(matches!(
            encode(&big),
            Err(ControlError::Encode(_) | ControlError::TooLarge { .. })
        ));
        assert!(matches!(
            decode::<ControlRequest>(&vec![0u8; MAX_CONTROL_MESSAGE_BYTES + 1]),
            Err(ControlError::TooLarge { .. })
        ));
    }

    #[test]
    fn a_length_prefix_claiming_gigabytes_is_an_error_not_an_allocation() {
        // Variant 0 (ActivatePolicy), then a varint string length of 2^32 (0xFC + u32 LE... the
        // standard config uses 0xFB for u32): the limit must stop it before allocating.
        let bytes = [0u8, 0xFC, 0, 0, 0, 0, 1, 0, 0, 0];
        assert!(decode::<ControlRequest>(&bytes).is_err());
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            let _ = decode::<ControlRequest>(&bytes);
            let _ = decode::<ControlReply>(&bytes);
        }

        #[test]
        fn arbitrary_names_round_trip(name in ".{0,200}", f in any::<f64>()) {
            let r = ControlRequest::ActivatePolicy { name: name.clone() };
            prop_assert_eq!(decode::<ControlRequest>(&encode(&r).unwrap()).unwrap(), r);
            let p = ControlRequest::SetParameter { key: name, value: ParamValue::Float(f) };
            let back: ControlRequest = decode(&encode(&p).unwrap()).unwrap();
            // NaN != NaN, so compare the bits.
            match (back, p) {
                (ControlRequest::SetParameter { value: ParamValue::Float(a), .. },
                 ControlRequest::SetParameter { value: ParamValue::Float(b), .. }) => prop_assert_eq!(a.to_bits(), b.to_bits()),
                _ => prop_assert!(false),
            }
        }
    }
}
