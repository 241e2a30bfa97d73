//! The guard's control plane (issue 5, part 4): what each [`ControlRequest`] does to a running
//! [`GuardCore`].
//!
//! The live loop calls [`handle`] only between cycles (after a commit, before the next plan),
//! so a swap always takes effect at a cycle boundary. The pre-compensator runs on its own thread
//! from the buffer, so nothing here (not even a candidate that hangs until its deadline) can
//! make it miss a tick.
//!
//! - `ActivatePolicy { name }`: connect to `policy/<name>`, health-check it (`probes` queries on
//!   the latest plant state, each answered within the core's per-query deadline with finite,
//!   plausible values), then make it the primary. A candidate that fails leaves the active
//!   policy in place and gets [`ControlReply::Refused`] saying why.
//! - `SetBackupPolicy { name }`: the same health check, then the fallback policy; `None` clears
//!   it (the fallback becomes the minimum-risk manoeuvre).
//! - `GetStatus`: a [`GuardStatus`].
//! - `SetParameter { key, value }`: `q_ac`, `r_ac` (Eq. 5 weights; numbers) or `delay` (an
//!   estimator spec; text). Anything else is refused, naming the known keys.

use crate::answer_time::AnswerTime;
use ipc_schema::service::validate_policy_name;
use ipc_schema::{ControlReply, ControlRequest, GuardStatus, ParamValue, VehicleState};

use crate::clock::Clock;
use crate::core::{GuardCore, PlanMode};
use crate::policy::Policy;

/// Opens a policy by name (live: an IPC client; tests: in-process policies).
pub trait Connector {
    fn connect(&mut self, name: &str) -> Result<Box<dyn Policy>, String>;
}

/// The parameters `SetParameter` knows.
pub const PARAMETERS: &[&str] = &["q_ac", "r_ac", "delay"];

/// What a request did, for the logs and the flight recorder.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub reply: ControlReply,
    /// A line for the record (`None` for read-only requests).
    pub event: Option<String>,
}

/// Carries out `request` on `core`. `state` is the latest plant state (the health check
/// queries candidates on it). See the module docs.
pub fn handle(
    request: ControlRequest,
    core: &mut GuardCore,
    connector: &mut dyn Connector,
    state: Option<&VehicleState>,
    clock: &dyn Clock,
    probes: u32,
) -> Outcome {
    if core.plan_mode() == PlanMode::PlanA {
        // The tube MPC is the controller: there is no policy to swap and no Eq. (5) to weigh.
        let what = match &request {
            ControlRequest::ActivatePolicy { name } => Some(format!("activate {name:?}")),
            ControlRequest::SetBackupPolicy { name: Some(name) } => {
                Some(format!("backup {name:?}"))
            }
            ControlRequest::SetParameter { key, .. }
                if matches!(key.strip_prefix("plan_b.").unwrap_or(key), "q_ac" | "r_ac") =>
            {
                Some(format!("parameter {key}"))
            }
            _ => None,
        };
        if let Some(what) = what {
            return refused(format!(
                "{what}: plan = \"a\" asks no policy (the tube MPC drives)"
            ));
        }
    }
    match request {
        ControlRequest::GetStatus => Outcome {
            reply: ControlReply::Status(status(core)),
            event: None,
        },
        ControlRequest::ActivatePolicy { name } => {
            if name == core.primary_name() {
                return done(format!("activate {name:?}: already the active policy"));
            }
            if Some(name.as_str()) == core.backup_name() {
                return refused(format!(
                    "activate {name:?}: it is the backup policy; set another backup first"
                ));
            }
            match checked_candidate(core, connector, &name, state, clock, probes) {
                Ok((p, time)) => {
                    let old = core.replace_primary_timed(p, time);
                    tracing::info!(from = old.name(), to = %name, "policy swapped");
                    done(format!("activate {name:?}: done (was {:?})", old.name()))
                }
                Err(why) => refused(format!("activate {name:?}: {why}")),
            }
        }
        ControlRequest::SetBackupPolicy { name: None } => {
            core.set_backup(None);
            done("backup cleared (fallback: minimum-risk manoeuvre)".into())
        }
        ControlRequest::SetBackupPolicy { name: Some(name) } => {
            if name == core.primary_name() {
                return refused(format!("backup {name:?}: it is the active policy"));
            }
            match checked_candidate(core, connector, &name, state, clock, probes) {
                Ok((p, time)) => {
                    core.set_backup_timed(Some(p), time);
                    done(format!("backup {name:?}: set"))
                }
                Err(why) => refused(format!("backup {name:?}: {why}")),
            }
        }
        ControlRequest::SetParameter { key, value } => set_parameter(core, &key, &value),
    }
}

fn done(event: String) -> Outcome {
    tracing::info!("{event}");
    Outcome {
        reply: ControlReply::Done,
        event: Some(event),
    }
}

fn refused(reason: String) -> Outcome {
    tracing::warn!("refused: {reason}");
    Outcome {
        event: Some(format!("refused: {reason}")),
        reply: ControlReply::Refused { reason },
    }
}

/// Connects and health-checks a candidate; the reason on failure.
fn checked_candidate(
    core: &GuardCore,
    connector: &mut dyn Connector,
    name: &str,
    state: Option<&VehicleState>,
    clock: &dyn Clock,
    probes: u32,
) -> Result<(Box<dyn Policy>, AnswerTime), String> {
    validate_policy_name(name).map_err(|e| e.to_string())?;
    let state = state.ok_or("no plant state yet to health-check it on")?;
    let mut candidate = connector.connect(name)?;
    let probes = probes.max(1);
    // The probes' round trips start the candidate's answer-time bound (guard::answer_time).
    let mut time = core.new_answer_time();
    for k in 1..=probes {
        core.check_policy_timed(&mut *candidate, state, clock, &mut time)
            .map_err(|f| format!("failed its health check (probe {k} of {probes}): {f}"))?;
    }
    Ok((candidate, time))
}

/// The core's status.
pub fn status(core: &GuardCore) -> GuardStatus {
    let shared = core.shared_plan();
    let ticks = shared.stats();
    let late_plans = shared.buffer().late_plans();
    let d = core.primary_deadlines();
    GuardStatus {
        active_policy: core.primary_name().to_owned(),
        backup_policy: core.backup_name().map(str::to_owned),
        mode: core.mode(),
        cycles: core.counters().cycles,
        fallback_count: u64::from(core.watchdog().counters().fallbacks),
        late_plans,
        clamped_commands: core.counters().plan_clamps + ticks.clamped,
        tc_estimate_s: core.tc_estimate_s(),
        estimator: core.delay_spec().to_owned(),
        query_deadline_s: d.query_s,
        cycle_deadline_s: d.cycle_s,
        answer_bound_s: d.bound_s.unwrap_or(f64::NAN),
    }
}

fn number(v: &ParamValue) -> Option<f64> {
    match v {
        ParamValue::Float(f) => Some(*f),
        ParamValue::Int(i) => Some(*i as f64),
        _ => None,
    }
}

fn set_parameter(core: &mut GuardCore, key: &str, value: &ParamValue) -> Outcome {
    let cfg = core.config();
    let (q, r) = (cfg.q_ac, cfg.r_ac);
    let result = match key.strip_prefix("plan_b.").unwrap_or(key) {
        "q_ac" | "r_ac" => match number(value) {
            None => Err(format!("{key} takes a number, got {value:?}")),
            Some(x) => {
                let (q, r) = if key.ends_with("q_ac") {
                    (x, r)
                } else {
                    (q, x)
                };
                core.set_qp_weights(q, r).map_err(|e| e.to_string())
            }
        },
        "delay" | "estimator" => match value {
            ParamValue::Text(spec) => core.set_delay(spec).map_err(|e| e.to_string()),
            other => Err(format!(
                "{key} takes an estimator spec (text), got {other:?}"
            )),
        },
        _ => Err(format!(
            "unknown parameter {key:?}; known: {}",
            PARAMETERS.join(", ")
        )),
    };
    match result {
        Ok(()) => done(format!("parameter {key} = {value:?}")),
        Err(why) => refused(format!("parameter {key}: {why}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;
    use crate::core::GuardConfig;
    use crate::policy::{Behaviour, InProcess, PolicyAnswer, PolicyFault, ScriptedPolicy};
    use ipc_schema::GuardMode;

    const MS: u64 = 1_000_000;

    fn steer(_: &VehicleState) -> PolicyAnswer {
        PolicyAnswer {
            steering_rad: 0.01,
            accel_mps2: 0.0,
        }
    }

    /// Candidates by name: `good*` answer, `slow` takes 50 ms per query on the shared clock,
    /// `nan` answers NaN, `dead` is dead, anything else cannot be connected.
    struct Fake {
        clock: SimClock,
        connects: Vec<String>,
    }

    impl Connector for Fake {
        fn connect(&mut self, name: &str) -> Result<Box<dyn Policy>, String> {
            self.connects.push(name.to_owned());
            let p = ScriptedPolicy::new(name, steer);
            Ok(match name {
                n if n.starts_with("good") => Box::new(p),
                "slow" => Box::new(p.with_clock(self.clock.clone(), 50 * MS)),
                "nan" => Box::new(p.during(
                    0,
                    u64::MAX,
                    Behaviour::Answer(PolicyAnswer {
                        steering_rad: f64::NAN,
                        accel_mps2: 0.0,
                    }),
                )),
                "dead" => Box::new(p.during(0, u64::MAX, Behaviour::Fault(PolicyFault::Dead))),
                other => return Err(format!("no such service {other}")),
            })
        }
    }

    fn setup() -> (GuardCore, Fake, SimClock, VehicleState) {
        let clock = SimClock::new(10 * MS);
        let core = GuardCore::new(
            GuardConfig::default(),
            Box::new(InProcess::new("first", steer)),
            None,
        )
        .unwrap();
        let state = VehicleState {
            stamp_ns: 10 * MS,
            speed_mps: 5.0,
            ..Default::default()
        };
        let fake = Fake {
            clock: clock.clone(),
            connects: Vec::new(),
        };
        (core, fake, clock, state)
    }

    fn activate(name: &str) -> ControlRequest {
        ControlRequest::ActivatePolicy { name: name.into() }
    }

    #[test]
    fn a_healthy_candidate_becomes_the_primary() {
        let (mut core, mut fake, clock, state) = setup();
        let o = handle(
            activate("good_b"),
            &mut core,
            &mut fake,
            Some(&state),
            &clock,
            3,
        );
        assert_eq!(o.reply, ControlReply::Done);
        assert_eq!(core.primary_name(), "good_b");
        assert!(o.event.unwrap().contains("was \"first\""));
    }

    #[test]
    fn failing_candidates_are_refused_and_the_active_policy_stays() {
        let (mut core, mut fake, clock, state) = setup();
        for (name, why) in [
            ("slow", "deadline"),
            ("nan", "non-finite"),
            ("dead", "dead"),
            ("absent", "no such service"),
            ("bad/name", "invalid"),
        ] {
            let o = handle(
                activate(name),
                &mut core,
                &mut fake,
                Some(&state),
                &clock,
                3,
            );
            match &o.reply {
                ControlReply::Refused { reason } => {
                    assert!(reason.contains(why), "{name}: {reason}")
                }
                r => panic!("{name}: {r:?}"),
            }
            assert_eq!(core.primary_name(), "first", "{name}");
        }
        // An invalid name is refused before any connection attempt.
        assert!(!fake.connects.iter().any(|c| c == "bad/name"));
    }

    #[test]
    fn no_state_no_swap() {
        let (mut core, mut fake, clock, _) = setup();
        let o = handle(activate("good_b"), &mut core, &mut fake, None, &clock, 3);
        assert!(matches!(o.reply, ControlReply::Refused { .. }));
        assert_eq!(core.primary_name(), "first");
    }

    #[test]
    fn every_probe_must_pass() {
        let (mut core, _, clock, state) = setup();
        // Healthy for the first two queries, dead from the third: 2 probes pass, 3 do not.
        struct FlakyConnector;
        impl Connector for FlakyConnector {
            fn connect(&mut self, name: &str) -> Result<Box<dyn Policy>, String> {
                let mut n = 0u32;
                Ok(Box::new(InProcess::new(name, move |_s: &VehicleState| {
                    n += 1;
                    PolicyAnswer {
                        steering_rad: if n >= 3 { f64::INFINITY } else { 0.0 },
                        accel_mps2: 0.0,
                    }
                })))
            }
        }
        let o = handle(
            activate("flaky"),
            &mut core,
            &mut FlakyConnector,
            Some(&state),
            &clock,
            3,
        );
        match o.reply {
            ControlReply::Refused { reason } => {
                assert!(reason.contains("probe 3 of 3"), "{reason}")
            }
            r => panic!("{r:?}"),
        }
        let o = handle(
            activate("flaky"),
            &mut core,
            &mut FlakyConnector,
            Some(&state),
            &clock,
            2,
        );
        assert_eq!(o.reply, ControlReply::Done);
    }

    #[test]
    fn backup_is_checked_set_and_cleared() {
        let (mut core, mut fake, clock, state) = setup();
        let set = |n: Option<&str>| ControlRequest::SetBackupPolicy {
            name: n.map(str::to_owned),
        };
        let o = handle(
            set(Some("nan")),
            &mut core,
            &mut fake,
            Some(&state),
            &clock,
            1,
        );
        assert!(matches!(o.reply, ControlReply::Refused { .. }));
        assert_eq!(core.backup_name(), None);
        let o = handle(
            set(Some("good_backup")),
            &mut core,
            &mut fake,
            Some(&state),
            &clock,
            1,
        );
        assert_eq!(o.reply, ControlReply::Done);
        assert_eq!(core.backup_name(), Some("good_backup"));
        // The backup cannot be activated as the primary while it is the backup.
        let o = handle(
            activate("good_backup"),
            &mut core,
            &mut fake,
            Some(&state),
            &clock,
            1,
        );
        assert!(matches!(o.reply, ControlReply::Refused { .. }));
        let o = handle(
            set(Some("first")),
            &mut core,
            &mut fake,
            Some(&state),
            &clock,
            1,
        );
        assert!(matches!(o.reply, ControlReply::Refused { .. }));
        let o = handle(set(None), &mut core, &mut fake, Some(&state), &clock, 1);
        assert_eq!(o.reply, ControlReply::Done);
        assert_eq!(core.backup_name(), None);
    }

    #[test]
    fn status_reports_the_core() {
        let (mut core, mut fake, clock, state) = setup();
        let o = handle(
            ControlRequest::GetStatus,
            &mut core,
            &mut fake,
            Some(&state),
            &clock,
            1,
        );
        let ControlReply::Status(s) = o.reply else {
            panic!("{o:?}")
        };
        assert_eq!(s.active_policy, "first");
        assert_eq!(s.backup_policy, None);
        assert_eq!(s.mode, GuardMode::Primary);
        assert_eq!(s.cycles, 0);
        assert_eq!(s.estimator, crate::estimators::DEFAULT_SPEC);
        assert!(o.event.is_none());
    }

    #[test]
    fn parameters_are_set_or_refused_by_name() {
        let (mut core, mut fake, clock, state) = setup();
        let mut set = |key: &str, value: ParamValue| {
            handle(
                ControlRequest::SetParameter {
                    key: key.into(),
                    value,
                },
                &mut core,
                &mut fake,
                Some(&state),
                &clock,
                1,
            )
            .reply
        };
        assert_eq!(set("q_ac", ParamValue::Float(7.5)), ControlReply::Done);
        assert_eq!(set("plan_b.r_ac", ParamValue::Int(0)), ControlReply::Done);
        assert_eq!(
            set("delay", ParamValue::Text("constant:0.02".into())),
            ControlReply::Done
        );
        for (key, value, why) in [
            ("q_ac", ParamValue::Float(-1.0), "q_ac"),
            ("q_ac", ParamValue::Text("x".into()), "number"),
            ("delay", ParamValue::Text("psychic".into()), "psychic"),
            ("delay", ParamValue::Bool(true), "spec"),
            ("horizon", ParamValue::Int(9), "known: q_ac, r_ac, delay"),
        ] {
            match set(key, value) {
                ControlReply::Refused { reason } => {
                    assert!(reason.contains(why), "{key}: {reason}")
                }
                r => panic!("{key}: {r:?}"),
            }
        }
        assert_eq!(core.config().q_ac, 7.5);
        assert_eq!(core.config().r_ac, 0.0);
        assert_eq!(core.delay_spec(), "constant:0.02");
    }

    #[test]
    fn weights_that_would_switch_plan_b_off_are_refused_and_leave_the_core_as_it_was() {
        let (mut core, mut fake, clock, state) = setup();
        let before = core.config().clone();
        for (key, value) in [
            ("r_ac", 1e300),
            ("q_ac", 1e308),
            ("q_ac", 0.0),
            ("r_ac", f64::NAN),
            ("q_ac", f64::INFINITY),
        ] {
            let reply = handle(
                ControlRequest::SetParameter {
                    key: key.into(),
                    value: ParamValue::Float(value),
                },
                &mut core,
                &mut fake,
                Some(&state),
                &clock,
                1,
            )
            .reply;
            match reply {
                ControlReply::Refused { reason } => {
                    assert!(reason.contains(&format!("{key} = ")), "{key}: {reason}");
                    assert!(reason.contains("must be a number in ["), "{key}: {reason}");
                }
                r => panic!("{key} = {value}: {r:?}"),
            }
        }
        assert_eq!(core.config(), &before);
        // The QP still solves: the core plans in Primary mode.
        let s = VehicleState {
            stamp_ns: clock.now_ns(),
            ..state
        };
        let r = core.cycle(&s, &clock);
        assert_eq!(r.mode, ipc_schema::GuardMode::Primary);
        assert_eq!(r.telemetry.qp_status, ipc_schema::GuardTelemetry::QP_SOLVED);
    }

    fn request_strategy() -> impl proptest::strategy::Strategy<Value = ControlRequest> {
        use proptest::prelude::*;
        let name = prop_oneof![
            Just("first".to_string()),
            Just("good_b".to_string()),
            Just("good_c".to_string()),
            Just("slow".to_string()),
            Just("nan".to_string()),
            Just("dead".to_string()),
            Just("absent".to_string()),
            ".{0,40}",
        ];
        let value = prop_oneof![
            any::<f64>().prop_map(ParamValue::Float),
            any::<i64>().prop_map(ParamValue::Int),
            any::<bool>().prop_map(ParamValue::Bool),
            ".{0,20}".prop_map(ParamValue::Text),
            Just(ParamValue::Text("constant:0.03".into())),
        ];
        let key = prop_oneof![
            Just("q_ac".to_string()),
            Just("r_ac".to_string()),
            Just("plan_b.q_ac".to_string()),
            Just("delay".to_string()),
            ".{0,12}",
        ];
        prop_oneof![
            name.clone()
                .prop_map(|name| ControlRequest::ActivatePolicy { name }),
            proptest::option::of(name).prop_map(|name| ControlRequest::SetBackupPolicy { name }),
            Just(ControlRequest::GetStatus),
            (key, value).prop_map(|(key, value)| ControlRequest::SetParameter { key, value }),
        ]
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 64, ..Default::default() })]
        /// Any sequence of requests: no panic; the primary changes exactly when an
        /// `ActivatePolicy` is answered `Done` (to the requested name), never otherwise; the
        /// backup is never the primary; the core's configuration stays valid; every refusal
        /// says why.
        #[test]
        fn any_request_sequence_keeps_the_guard_consistent(
            requests in proptest::collection::vec(request_strategy(), 1..24)
        ) {
            let (mut core, mut fake, clock, state) = setup();
            for r in requests {
                let before = core.primary_name().to_owned();
                let activate = match &r {
                    ControlRequest::ActivatePolicy { name } => Some(name.clone()),
                    _ => None,
                };
                let o = handle(r, &mut core, &mut fake, Some(&state), &clock, 2);
                match (&o.reply, activate) {
                    (ControlReply::Done, Some(name)) => proptest::prop_assert_eq!(core.primary_name(), name.as_str()),
                    (_, _) => {
                        if !matches!(o.reply, ControlReply::Done) {
                            proptest::prop_assert_eq!(core.primary_name(), before.as_str());
                        }
                    }
                }
                if let ControlReply::Refused { reason } = &o.reply {
                    proptest::prop_assert!(!reason.is_empty());
                }
                proptest::prop_assert!(core.backup_name() != Some(core.primary_name()));
                proptest::prop_assert!(core.config().validate().is_ok());
            }
        }
    }
}
