//! A machine-readable manifest of the whole contract, for clients in other languages.
//!
//! `guard ipc-layout --json` prints [`manifest`]: every `#[repr(C)]` payload with its iceoryx2
//! type name, size, alignment and each field's offset, size and type; the control plane's
//! bincode types as traced from the real `serde` types by `serde-reflection` (so variant
//! indices and field order come from the Rust definitions, not from a second hand-written
//! list); the service names and settings; the flag and fault bits; and the domain's tag
//! derivation. The Python client (`clients/python`) builds its `ctypes` structures and its
//! bincode codec from a committed copy of this manifest, and a test fails when the two differ.
//!
//! The payload field lists below name each field once; `offset_of!` makes the compiler check
//! the names, and [`tests::fields_cover_every_byte`] fails if a field is added to a payload
//! without being added here (the listed fields would no longer tile the struct).

use std::mem::{align_of, offset_of, size_of};

use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;
use serde_reflection::{Registry, Tracer, TracerConfig};

use crate::control::{ControlReply, ControlRequest, ParamValue, MAX_CONTROL_MESSAGE_BYTES};
use crate::payload::{
    ActuatorCommand, GuardMode, GuardTelemetry, PolicyAction, PolicyQuery, VehicleState,
    POLICY_NAME_CAPACITY,
};
use crate::transport::{COMMAND_BUFFER, STATE_MAX_BUFFER, TELEMETRY_BUFFER};

/// Bumped when the manifest's own shape changes (not when a payload changes).
pub const MANIFEST_FORMAT: u32 = 1;

/// The whole contract.
#[derive(Debug, Clone, Serialize)]
pub struct Manifest {
    pub manifest_format: u32,
    /// The `ipc_schema` crate version.
    pub schema_version: &'static str,
    pub payloads: Vec<PayloadLayout>,
    pub control: ControlSchema,
    pub services: Vec<ServiceSpec>,
    pub constants: Vec<Constant>,
    pub domain: DomainSpec,
}

/// One `#[repr(C)]` payload.
#[derive(Debug, Clone, Serialize)]
pub struct PayloadLayout {
    /// The Rust type (and the Python class) name.
    pub name: &'static str,
    /// The name iceoryx2 compares when a service is opened (`ZeroCopySend::type_name`).
    pub type_name: &'static str,
    pub size: usize,
    pub align: usize,
    pub fields: Vec<FieldLayout>,
}

/// One field of a payload.
#[derive(Debug, Clone, Serialize)]
pub struct FieldLayout {
    pub name: &'static str,
    pub offset: usize,
    pub size: usize,
    /// `u32`, `u64`, `f64`, `[T; N]`, or the name of another payload.
    pub ty: String,
}

/// The control plane's encoding and types.
#[derive(Debug, Clone, Serialize)]
pub struct ControlSchema {
    /// How the types are put on the wire.
    pub encoding: &'static str,
    pub max_message_bytes: usize,
    pub request: &'static str,
    pub reply: &'static str,
    /// `serde-reflection` formats of every type reachable from the request and the reply:
    /// enums map variant index to `{name: format}`, structs list their fields in order.
    pub registry: Registry,
}

/// One service of a domain.
#[derive(Debug, Clone, Serialize)]
pub struct ServiceSpec {
    /// The name below `delayguard/<domain>/` (`<name>` is a policy name).
    pub name: &'static str,
    pub pattern: &'static str,
    pub payload: &'static str,
    /// The response payload of a request-response service.
    pub response: Option<&'static str>,
    /// Settings every process must ask for (or leave unset) when opening the service.
    pub settings: Vec<(&'static str, serde_json::Value)>,
}

/// A named bit or number.
#[derive(Debug, Clone, Serialize)]
pub struct Constant {
    pub name: String,
    pub value: u64,
}

/// How a domain name becomes iceoryx2 configuration keys.
#[derive(Debug, Clone, Serialize)]
pub struct DomainSpec {
    pub service_root: &'static str,
    pub tag: &'static str,
    pub fnv1a64_offset_basis: u64,
    pub fnv1a64_prime: u64,
    pub tag_mask: u64,
    /// Value of the iceoryx2 key `global.prefix`.
    pub global_prefix: &'static str,
    /// Value of the iceoryx2 key `global.root-path`.
    pub global_root_path: &'static str,
    pub max_domain_len: usize,
    pub name_chars: &'static str,
}

/// Field types the manifest can name.
trait FieldType {
    fn ty() -> String;
}

macro_rules! scalar {
    ($($t:ty),*) => { $(impl FieldType for $t { fn ty() -> String { stringify!($t).into() } })* };
}
scalar!(u32, u64, f64, u8);

impl<T: FieldType, const N: usize> FieldType for [T; N] {
    fn ty() -> String {
        format!("[{}; {N}]", T::ty())
    }
}

impl FieldType for VehicleState {
    fn ty() -> String {
        "VehicleState".into()
    }
}

fn field<S, F: FieldType>(name: &'static str, offset: usize, _get: fn(&S) -> &F) -> FieldLayout {
    FieldLayout {
        name,
        offset,
        size: size_of::<F>(),
        ty: F::ty(),
    }
}

macro_rules! payload {
    ($t:ident { $($f:ident),* $(,)? }) => {{
        PayloadLayout {
            name: stringify!($t),
            // SAFETY: `type_name` only returns the name given in `#[type_name(..)]`.
            type_name: unsafe { <$t as ZeroCopySend>::type_name() },
            size: size_of::<$t>(),
            align: align_of::<$t>(),
            fields: vec![$(field(stringify!($f), offset_of!($t, $f), |s: &$t| &s.$f)),*],
        }
    }};
}

/// Every payload's layout.
pub fn payloads() -> Vec<PayloadLayout> {
    vec![
        payload!(VehicleState {
            stamp_ns,
            seq,
            x_m,
            y_m,
            yaw_rad,
            speed_mps,
            lateral_velocity_mps,
            yaw_rate_radps,
            steering_actual_rad,
            flags,
            _pad,
        }),
        payload!(ActuatorCommand {
            seq,
            valid_from_ns,
            steering_rad,
            accel_mps2,
            source,
            flags,
        }),
        payload!(PolicyQuery {
            query_id,
            cycle_id,
            state
        }),
        payload!(PolicyAction {
            query_id,
            steering_rad,
            accel_mps2,
            status,
            _pad,
        }),
        payload!(GuardTelemetry {
            cycle_id,
            state_stamp_ns,
            tc_observed_s,
            tc_estimate_s,
            td_estimate_s,
            filter_prediction_s,
            filter_p_s2,
            filter_q_s2,
            filter_r_s2,
            filter_gamma,
            qp_solve_time_s,
            qp_iterations,
            qp_status,
            mode,
            fallback_count,
            late_plans,
            clamped_commands,
            active_policy,
            faults,
            _pad,
        }),
    ]
}

/// The control plane's types, traced from their `serde` definitions.
///
/// `serde-reflection` learns an enum's variants only when asked for that enum as a root, so
/// every enum reachable from a request or reply is listed here; a new one makes this panic
/// naming it (`MissingVariants`), and the fix is one more line.
pub fn control_registry() -> Registry {
    fn trace<T: for<'de> serde::Deserialize<'de>>(tracer: &mut Tracer) {
        tracer
            .trace_simple_type::<T>()
            .unwrap_or_else(|e| panic!("{} is not traceable: {e}", std::any::type_name::<T>()));
    }
    let mut tracer = Tracer::new(TracerConfig::default());
    trace::<ControlRequest>(&mut tracer);
    trace::<ControlReply>(&mut tracer);
    trace::<ParamValue>(&mut tracer);
    trace::<GuardMode>(&mut tracer);
    tracer
        .registry()
        .unwrap_or_else(|e| panic!("control types not fully traced (add a trace line): {e:?}"))
}

fn services() -> Vec<ServiceSpec> {
    use serde_json::json;
    let pubsub = |name, payload, settings| ServiceSpec {
        name,
        pattern: "publish-subscribe",
        payload,
        response: None,
        settings,
    };
    let reqres = |name, payload, response, settings| ServiceSpec {
        name,
        pattern: "request-response",
        payload,
        response: Some(response),
        settings,
    };
    vec![
        pubsub(
            "plant/state",
            "VehicleState",
            vec![
                ("history_size", json!(1)),
                ("subscriber_max_buffer_size", json!(STATE_MAX_BUFFER)),
                ("enable_safe_overflow", json!(true)),
            ],
        ),
        pubsub(
            "plant/command",
            "ActuatorCommand",
            vec![
                ("max_publishers", json!(1)),
                ("subscriber_max_buffer_size", json!(COMMAND_BUFFER)),
                ("history_size", json!(0)),
                ("enable_safe_overflow", json!(true)),
            ],
        ),
        pubsub(
            "guard/telemetry",
            "GuardTelemetry",
            vec![
                ("subscriber_max_buffer_size", json!(TELEMETRY_BUFFER)),
                ("enable_safe_overflow", json!(true)),
            ],
        ),
        reqres(
            "policy/<name>",
            "PolicyQuery",
            "PolicyAction",
            vec![
                ("max_servers", json!(1)),
                ("enable_safe_overflow_for_responses", json!(true)),
            ],
        ),
        reqres(
            "guard/control",
            "[u8]",
            "[u8]",
            vec![
                ("max_servers", json!(1)),
                ("initial_max_slice_len", json!(MAX_CONTROL_MESSAGE_BYTES)),
            ],
        ),
    ]
}

fn constants() -> Vec<Constant> {
    let c = |name: &str, value: u64| Constant {
        name: name.to_owned(),
        value,
    };
    vec![
        c("POLICY_NAME_CAPACITY", POLICY_NAME_CAPACITY as u64),
        c(
            "VehicleState.FLAG_OFF_TRACK",
            VehicleState::FLAG_OFF_TRACK.into(),
        ),
        c(
            "VehicleState.FLAG_LOSS_OF_CONTROL",
            VehicleState::FLAG_LOSS_OF_CONTROL.into(),
        ),
        c(
            "VehicleState.FLAG_SAFE_STOP",
            VehicleState::FLAG_SAFE_STOP.into(),
        ),
        c(
            "ActuatorCommand.FLAG_CLAMPED",
            ActuatorCommand::FLAG_CLAMPED.into(),
        ),
        c(
            "GuardTelemetry.FAULT_POLICY",
            GuardTelemetry::FAULT_POLICY.into(),
        ),
        c(
            "GuardTelemetry.FAULT_CYCLE_OVERRUN",
            GuardTelemetry::FAULT_CYCLE_OVERRUN.into(),
        ),
        c(
            "GuardTelemetry.FAULT_STALE_STATE",
            GuardTelemetry::FAULT_STALE_STATE.into(),
        ),
        c(
            "GuardTelemetry.FAULT_INVALID_STATE",
            GuardTelemetry::FAULT_INVALID_STATE.into(),
        ),
        c(
            "GuardTelemetry.FAULT_PLANT_EPOCH",
            GuardTelemetry::FAULT_PLANT_EPOCH.into(),
        ),
        c(
            "GuardTelemetry.FAULT_FUTURE_STATE",
            GuardTelemetry::FAULT_FUTURE_STATE.into(),
        ),
        c(
            "GuardTelemetry.FAULT_IMPLAUSIBLE_STATE",
            GuardTelemetry::FAULT_IMPLAUSIBLE_STATE.into(),
        ),
        c(
            "GuardTelemetry.FAULT_QP_FAILED",
            GuardTelemetry::FAULT_QP_FAILED.into(),
        ),
        c(
            "GuardTelemetry.FAULT_PLANT_LOST",
            GuardTelemetry::FAULT_PLANT_LOST.into(),
        ),
        c(
            "GuardTelemetry.FAULT_CLOCK_RESYNC",
            GuardTelemetry::FAULT_CLOCK_RESYNC.into(),
        ),
        c("GuardTelemetry.QP_SOLVED", GuardTelemetry::QP_SOLVED.into()),
        c(
            "GuardTelemetry.QP_ALMOST_SOLVED",
            GuardTelemetry::QP_ALMOST_SOLVED.into(),
        ),
        c("GuardTelemetry.QP_FAILED", GuardTelemetry::QP_FAILED.into()),
    ]
}

/// The whole manifest (see the module docs).
pub fn manifest() -> Manifest {
    Manifest {
        manifest_format: MANIFEST_FORMAT,
        schema_version: env!("CARGO_PKG_VERSION"),
        payloads: payloads(),
        control: ControlSchema {
            encoding: "bincode 2 standard configuration: little-endian, unsigned integers as \
                       varints (< 251: one byte; 0xFB + u16; 0xFC + u32; 0xFD + u64), signed \
                       integers zig-zag then varint, f64 as 8 bytes, bool as one byte, enum \
                       variant index as a varint u32, strings and sequences as a varint length \
                       then the bytes, Option as one byte 0/1 then the value",
            max_message_bytes: MAX_CONTROL_MESSAGE_BYTES,
            request: "ControlRequest",
            reply: "ControlReply",
            registry: control_registry(),
        },
        services: services(),
        constants: constants(),
        domain: DomainSpec {
            service_root: "delayguard/<domain>/",
            tag: "FNV-1a 64 of the domain name's UTF-8 bytes, low 48 bits, 12 lower-case hex \
                  digits",
            fnv1a64_offset_basis: 0xcbf2_9ce4_8422_2325,
            fnv1a64_prime: 0x0000_0100_0000_01b3,
            tag_mask: 0xffff_ffff_ffff,
            global_prefix: "dg<tag>_",
            global_root_path: "/tmp/dg-iox2/<tag>/",
            max_domain_len: crate::service::MAX_DOMAIN_LEN,
            name_chars: "A-Za-z0-9_-",
        },
    }
}

/// [`manifest`] as pretty JSON (what `guard ipc-layout --json` prints), with a final newline.
pub fn manifest_json() -> String {
    let mut s = serde_json::to_string_pretty(&manifest()).expect("the manifest serialises");
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_reflection::{ContainerFormat, Format, Named, VariantFormat};

    #[test]
    fn fields_cover_every_byte() {
        // No implicit padding and no field missing from the manifest: the listed fields,
        // in offset order, tile the struct exactly.
        for p in payloads() {
            let mut next = 0;
            for f in &p.fields {
                assert_eq!(
                    f.offset, next,
                    "{}.{} is not where expected",
                    p.name, f.name
                );
                next = f.offset + f.size;
            }
            assert_eq!(next, p.size, "{}: fields do not cover the struct", p.name);
        }
    }

    #[test]
    fn payload_sizes_match_the_readme() {
        let sizes: Vec<_> = payloads().iter().map(|p| (p.name, p.size)).collect();
        assert_eq!(
            sizes,
            [
                ("VehicleState", 80),
                ("ActuatorCommand", 40),
                ("PolicyQuery", 96),
                ("PolicyAction", 32),
                ("GuardTelemetry", 168),
            ]
        );
        let q = &payloads()[2];
        assert_eq!(q.fields[2].ty, "VehicleState");
        assert_eq!(payloads()[4].fields[9].ty, "[f64; 2]");
        assert_eq!(payloads()[4].type_name, "delayguard::GuardTelemetry");
    }

    fn variants(reg: &Registry, name: &str) -> Vec<(u32, String)> {
        match &reg[name] {
            ContainerFormat::Enum(v) => v.iter().map(|(i, n)| (*i, n.name.clone())).collect(),
            other => panic!("{name} is not an enum: {other:?}"),
        }
    }

    #[test]
    fn control_registry_has_the_variant_indices_bincode_uses() {
        let reg = control_registry();
        assert_eq!(
            variants(&reg, "ControlRequest"),
            [
                (0, "ActivatePolicy".into()),
                (1, "SetBackupPolicy".into()),
                (2, "GetStatus".into()),
                (3, "SetParameter".into())
            ]
        );
        assert_eq!(
            variants(&reg, "ControlReply"),
            [
                (0, "Done".into()),
                (1, "Status".into()),
                (2, "Refused".into())
            ]
        );
        assert_eq!(variants(&reg, "ParamValue")[3], (3, "Text".into()));
        // The index is the wire byte: check it against bincode itself.
        let bytes = crate::control::encode(&ControlRequest::GetStatus).unwrap();
        assert_eq!(bytes, [2]);
        let ContainerFormat::Struct(fields) = &reg["GuardStatus"] else {
            panic!("GuardStatus is a struct");
        };
        assert_eq!(
            fields[1],
            Named {
                name: "backup_policy".into(),
                value: Format::Option(Box::new(Format::Str))
            }
        );
        let ContainerFormat::Enum(req) = &reg["ControlRequest"] else {
            unreachable!()
        };
        assert!(matches!(req[&2].value, VariantFormat::Unit));
    }

    #[test]
    fn manifest_json_is_stable_and_parses() {
        let a = manifest_json();
        assert_eq!(a, manifest_json());
        let v: serde_json::Value = serde_json::from_str(&a).unwrap();
        assert_eq!(v["payloads"][0]["type_name"], "delayguard::VehicleState");
        assert_eq!(v["control"]["max_message_bytes"], 4096);
    }
}
