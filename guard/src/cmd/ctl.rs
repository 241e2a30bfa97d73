//! `guard ctl`: a client of a running guard's control plane and telemetry.
//!
//! ```text
//! guard ctl --domain D status [--json]     # what the guard is doing (table, or one JSON object)
//! guard ctl --domain D activate NAME       # health-check policy/NAME, then plan with it
//! guard ctl --domain D backup NAME|--clear # the fallback policy, or none (minimum risk)
//! guard ctl --domain D set KEY VALUE       # a run-time parameter (q_ac, r_ac, delay)
//! guard ctl --domain D watch [--json]      # one line of live telemetry per interval
//! ```
//!
//! Exit status: 0 done; 1 an error (bad argument, IPC failure, undecodable reply); 2 usage
//! (clap); 3 the guard refused the request (its reason is printed); 4 no guard serves the
//! domain, or it did not answer within `--timeout-s` (for `watch`: no telemetry within it).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use ipc_schema::transport::{remove_domain_if_unused, CallError, DomainNode, Wake};
use ipc_schema::{
    ControlReply, ControlRequest, Domain, GuardMode, GuardStatus, GuardTelemetry, ParamValue,
};

use super::Exit;

/// Exit status when the guard refused the request.
pub const EXIT_REFUSED: u8 = 3;
/// Exit status when no guard answered.
pub const EXIT_NO_GUARD: u8 = 4;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The guard's domain (`ipc.domain` of its configuration).
    #[arg(long, value_name = "NAME", default_value = "delayguard", global = true)]
    pub domain: String,
    /// How long to wait for the guard's reply (an `activate` includes the health check).
    #[arg(long, value_name = "S", default_value_t = 5.0, global = true)]
    pub timeout_s: f64,
    #[command(subcommand)]
    pub command: CtlCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum CtlCommand {
    /// Print the guard's status: active and backup policy, mode, counters, estimator.
    Status {
        /// One JSON object (the `GuardStatus` fields) instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Health-check the policy served as NAME, then make it the primary (at a cycle boundary).
    Activate { name: String },
    /// Set the backup policy to NAME (health-checked), or clear it with --clear.
    Backup {
        #[arg(required_unless_present = "clear", conflicts_with = "clear")]
        name: Option<String>,
        /// No backup: a fallback is the minimum-risk manoeuvre.
        #[arg(long)]
        clear: bool,
    },
    /// Set a run-time parameter: `q_ac`, `r_ac` (numbers) or `delay` (an estimator spec).
    Set {
        key: String,
        /// `true`/`false` is a Bool, an integer an Int, a number a Float, anything else Text.
        value: String,
        /// Send VALUE as text even if it looks like a number or a bool.
        #[arg(long)]
        text: bool,
    },
    /// Measure a policy's answer time (query round trip) and print deadlines sized for it.
    ///
    /// Sends `--queries` queries to policy/NAME (on the latest plant state if a plant runs in
    /// the domain, else on a state at rest at the origin), one at a time like the guard, and
    /// prints the round-trip percentiles and the `query_deadline_s` / `cycle_deadline_s`
    /// that the sizing rule in docs/live.md derives from them.
    Probe {
        name: String,
        #[arg(long, value_name = "N", default_value_t = 2000)]
        queries: u32,
        /// How this client waits for each answer (as the guard's `ipc.wake`).
        #[arg(long, value_name = "busy|event", default_value = "event")]
        wake: Wake,
        /// The planning horizon N of the guard that will query it (`guard.horizon`).
        #[arg(long, value_name = "N", default_value_t = 8)]
        horizon: u32,
        /// One JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Print live telemetry, one line per interval, until SIGINT (or --count lines).
    Watch {
        /// Seconds between lines (each line shows the latest cycle).
        #[arg(long, value_name = "S", default_value_t = 0.5)]
        every_s: f64,
        /// Stop after this many lines (0: until SIGINT).
        #[arg(long, value_name = "N", default_value_t = 0)]
        count: u64,
        /// One JSON object per line (every `GuardTelemetry` field).
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let domain = Domain::new(&args.domain).context("--domain")?;
    anyhow::ensure!(
        args.timeout_s.is_finite() && args.timeout_s > 0.0 && args.timeout_s <= 3600.0,
        "--timeout-s must be in (0, 3600], got {}",
        args.timeout_s
    );
    let timeout = Duration::from_secs_f64(args.timeout_s);
    let result = {
        let node = DomainNode::new(&domain, "guard-ctl")?;
        match args.command {
            CtlCommand::Watch {
                every_s,
                count,
                json,
            } => watch(&node, timeout, every_s, count, json),
            CtlCommand::Probe {
                name,
                queries,
                wake,
                horizon,
                json,
            } => probe(&node, &name, queries, wake, horizon, json, timeout),
            cmd => request(&node, cmd, timeout),
        }
    };
    // A `ctl` against a domain nobody runs would otherwise leave the files it created.
    if let Err(e) = remove_domain_if_unused(&domain) {
        tracing::debug!(%e, "domain clean-up after ctl");
    }
    result
}

/// Parses a `set` value: bool, then integer, then float, else text.
pub fn parse_value(value: &str, text: bool) -> ParamValue {
    if text {
        return ParamValue::Text(value.to_owned());
    }
    if let Ok(b) = value.parse::<bool>() {
        ParamValue::Bool(b)
    } else if let Ok(i) = value.parse::<i64>() {
        ParamValue::Int(i)
    } else if let Ok(f) = value.parse::<f64>() {
        ParamValue::Float(f)
    } else {
        ParamValue::Text(value.to_owned())
    }
}

fn request(node: &DomainNode, cmd: CtlCommand, timeout: Duration) -> anyhow::Result<()> {
    let (req, json) = match cmd {
        CtlCommand::Status { json } => (ControlRequest::GetStatus, json),
        CtlCommand::Activate { name } => (ControlRequest::ActivatePolicy { name }, false),
        CtlCommand::Backup { name, clear } => (
            ControlRequest::SetBackupPolicy {
                name: if clear { None } else { name },
            },
            false,
        ),
        CtlCommand::Set { key, value, text } => (
            ControlRequest::SetParameter {
                value: parse_value(&value, text),
                key,
            },
            false,
        ),
        CtlCommand::Watch { .. } | CtlCommand::Probe { .. } => {
            unreachable!("handled by the caller")
        }
    };
    let mut client = node.control_client(Wake::Event)?;
    let reply = client.request(&req, timeout).map_err(|e| match e {
        CallError::NoServer { .. } | CallError::Timeout { .. } => anyhow::Error::new(Exit {
            code: EXIT_NO_GUARD,
            message: format!("domain {:?}: {e}", node.domain().as_str()),
        }),
        e => anyhow::Error::new(e).context("control request"),
    })?;
    match reply {
        ControlReply::Status(status) if json => {
            println!("{}", serde_json::to_string(&status)?);
        }
        ControlReply::Status(status) => print!("{}", status_table(&status)),
        ControlReply::Done => println!("done: {}", describe(&req)),
        ControlReply::Refused { reason } => {
            return Err(Exit {
                code: EXIT_REFUSED,
                message: format!("refused: {reason}"),
            }
            .into())
        }
    }
    Ok(())
}

fn describe(req: &ControlRequest) -> String {
    match req {
        ControlRequest::ActivatePolicy { name } => format!("{name} is the active policy"),
        ControlRequest::SetBackupPolicy { name: Some(n) } => format!("{n} is the backup policy"),
        ControlRequest::SetBackupPolicy { name: None } => {
            "no backup policy (fallback: minimum-risk manoeuvre)".into()
        }
        ControlRequest::SetParameter { key, value } => format!("{key} = {value:?}"),
        ControlRequest::GetStatus => "status".into(),
    }
}

fn mode_name(mode: GuardMode) -> &'static str {
    match mode {
        GuardMode::Primary => "primary",
        GuardMode::Backup => "backup",
        GuardMode::MinimumRisk => "minimum-risk",
        GuardMode::Passthrough => "passthrough",
    }
}

/// The human-readable status.
pub fn status_table(s: &GuardStatus) -> String {
    let rows = [
        ("active policy", s.active_policy.clone()),
        (
            "backup policy",
            s.backup_policy
                .clone()
                .unwrap_or_else(|| "- (minimum risk)".into()),
        ),
        ("mode", mode_name(s.mode).into()),
        ("cycles", s.cycles.to_string()),
        ("fallbacks", s.fallback_count.to_string()),
        ("late plans", s.late_plans.to_string()),
        ("clamped commands", s.clamped_commands.to_string()),
        ("t_c estimate", format!("{:.2} ms", s.tc_estimate_s * 1e3)),
        ("estimator", s.estimator.clone()),
        (
            "query deadline",
            format!(
                "{:.2} ms ({})",
                s.query_deadline_s * 1e3,
                if s.answer_bound_s.is_finite() {
                    format!("answer-time bound {:.3} ms", s.answer_bound_s * 1e3)
                } else {
                    "configured: answer time not learned yet".into()
                }
            ),
        ),
        (
            "cycle deadline",
            format!("{:.2} ms", s.cycle_deadline_s * 1e3),
        ),
    ];
    rows.iter().map(|(k, v)| format!("{k:<17} {v}\n")).collect()
}

/// One telemetry record as JSON, every field by its Rust name.
pub fn telemetry_json(t: &GuardTelemetry) -> serde_json::Value {
    serde_json::json!({
        "cycle_id": t.cycle_id,
        "state_stamp_ns": t.state_stamp_ns,
        "tc_observed_s": t.tc_observed_s,
        "tc_estimate_s": t.tc_estimate_s,
        "td_estimate_s": t.td_estimate_s,
        "filter_prediction_s": t.filter_prediction_s,
        "filter_p_s2": t.filter_p_s2,
        "filter_q_s2": t.filter_q_s2,
        "filter_r_s2": t.filter_r_s2,
        "filter_gamma": t.filter_gamma,
        "qp_solve_time_s": t.qp_solve_time_s,
        "qp_iterations": t.qp_iterations,
        "qp_status": t.qp_status,
        "mode": t.mode,
        "fallback_count": t.fallback_count,
        "late_plans": t.late_plans,
        "clamped_commands": t.clamped_commands,
        "active_policy": t.active_policy_name(),
        "faults": t.faults,
    })
}

fn telemetry_line(t: &GuardTelemetry) -> String {
    let mode = GuardMode::from_u32(t.mode).map_or("?", mode_name);
    format!(
        "cycle {:>7}  plant {:>9.3} s  policy {:<16} mode {:<12} t_c {:>6.2} ms  bound {:>6.2} ms  fallbacks {}  late {}  faults {:#x}",
        t.cycle_id,
        t.state_stamp_ns as f64 * 1e-9,
        t.active_policy_name(),
        mode,
        t.tc_observed_s * 1e3,
        t.tc_estimate_s * 1e3,
        t.fallback_count,
        t.late_plans,
        t.faults
    )
}

fn watch(
    node: &DomainNode,
    timeout: Duration,
    every_s: f64,
    count: u64,
    json: bool,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        every_s.is_finite() && (0.0..=3600.0).contains(&every_s),
        "--every-s must be in [0, 3600], got {every_s}"
    );
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the signal handler")?;
    }
    let telemetry = node.telemetry_subscriber(Wake::Event)?;
    let every = Duration::from_secs_f64(every_s);
    let mut printed = 0u64;
    let mut last_seen = Instant::now();
    let mut next_print = Instant::now();
    let mut latest: Option<GuardTelemetry> = None;
    while !stop.load(Ordering::SeqCst) {
        if let Some(t) = telemetry.wait(Duration::from_millis(100))? {
            latest = Some(t);
            last_seen = Instant::now();
            while let Some(t) = telemetry.try_receive()? {
                latest = Some(t);
            }
        } else if last_seen.elapsed() > timeout {
            return Err(Exit {
                code: EXIT_NO_GUARD,
                message: format!(
                    "domain {:?}: no guard telemetry for {:.1} s",
                    node.domain().as_str(),
                    timeout.as_secs_f64()
                ),
            }
            .into());
        }
        if Instant::now() >= next_print {
            if let Some(t) = latest.take() {
                if json {
                    println!("{}", telemetry_json(&t));
                } else {
                    println!("{}", telemetry_line(&t));
                }
                printed += 1;
                next_print = Instant::now() + every;
                if count > 0 && printed >= count {
                    break;
                }
            }
        }
    }
    Ok(())
}

/// Deadlines sized for a policy's measured answer times (docs/live.md, "Sizing the
/// deadlines"): a query may take `QUERY_MARGIN` times the slowest answer seen (at least 2 ms,
/// for scheduling jitter the probe did not see); a cycle holds `horizon` typical-slow answers
/// (p99), one slowest one (a query at its deadline), plus `QP_BUDGET_S` for the QP and the
/// shift. Returns `(query_deadline_s, cycle_deadline_s)`.
pub fn sized_deadlines(p99_s: f64, max_answer_s: f64, horizon: u32) -> (f64, f64) {
    let query = (QUERY_MARGIN * max_answer_s).max(0.002);
    let cycle = f64::from(horizon) * p99_s + query + QP_BUDGET_S;
    (query, cycle)
}

/// Margin on the slowest observed answer.
pub const QUERY_MARGIN: f64 = 3.0;
/// Time a cycle needs besides the queries (Plan-B QP, shift, bookkeeping), seconds.
pub const QP_BUDGET_S: f64 = 0.01;

/// The `p`-quantile (nearest rank) of sorted values.
fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[k - 1]
}

fn probe(
    node: &DomainNode,
    name: &str,
    queries: u32,
    wake: Wake,
    horizon: u32,
    json: bool,
    timeout: Duration,
) -> anyhow::Result<()> {
    use ipc_schema::transport::QueryError;
    use ipc_schema::{PolicyQuery, PolicyStatus, VehicleState};
    anyhow::ensure!(
        (1..=1_000_000).contains(&queries),
        "--queries must be in [1, 1000000]"
    );
    let mut client = node.policy_client(name, wake)?;
    let states = node.state_subscriber(Wake::BusyPoll)?;
    let mut state = states.latest()?.unwrap_or(VehicleState::default());
    let mut times_s = Vec::with_capacity(queries as usize);
    let mut not_ok = 0u32;
    for k in 0..queries {
        if let Some(s) = states.latest()? {
            state = s;
        }
        let q = PolicyQuery {
            query_id: u64::from(k) + 1,
            cycle_id: u64::from(k),
            state,
        };
        let sent = Instant::now();
        match client.query(&q, timeout) {
            Ok(a) => {
                times_s.push(sent.elapsed().as_secs_f64());
                if a.status != PolicyStatus::Ok as u32 {
                    not_ok += 1;
                }
            }
            Err(e @ (QueryError::NoServer { .. } | QueryError::Timeout { .. })) => {
                return Err(Exit {
                    code: EXIT_NO_GUARD,
                    message: format!(
                        "policy {name:?} in domain {:?}: {e}",
                        node.domain().as_str()
                    ),
                }
                .into())
            }
            Err(e) => return Err(anyhow::Error::new(e).context("policy query")),
        }
    }
    let mut sorted = times_s.clone();
    sorted.sort_by(f64::total_cmp);
    let max = *sorted.last().unwrap_or(&f64::NAN);
    let (query_s, cycle_s) = sized_deadlines(quantile(&sorted, 0.99), max, horizon);
    let report = serde_json::json!({
        "policy": name,
        "queries": queries,
        "wake": wake.to_string(),
        "not_ok": not_ok,
        "round_trip_s": {
            "median": quantile(&sorted, 0.5),
            "p90": quantile(&sorted, 0.9),
            "p99": quantile(&sorted, 0.99),
            "p999": quantile(&sorted, 0.999),
            "max": max,
        },
        "sized": { "query_deadline_s": query_s, "cycle_deadline_s": cycle_s, "horizon": horizon },
    });
    if json {
        println!("{report}");
    } else {
        let ms = |p: f64| quantile(&sorted, p) * 1e3;
        println!(
            "policy {name}: {queries} queries ({wake} wake-up), {not_ok} not ok\n\
             round trip ms: median {:.3}  p90 {:.3}  p99 {:.3}  p99.9 {:.3}  max {:.3}\n\
             sized for it (horizon {horizon}): query_deadline_s = {query_s:.4}  cycle_deadline_s = {cycle_s:.4}{}",
            ms(0.5),
            ms(0.9),
            ms(0.99),
            ms(0.999),
            max * 1e3,
            if cycle_s > 0.04 {
                "\n(more than the default dt_s of 0.04 s: at this load expect late plans, or use a longer dt_s)"
            } else {
                ""
            }
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_are_sized_from_the_slowest_answer() {
        // 0.5 ms slowest answer: the 2 ms floor; 9 queries + 10 ms.
        // 0.5 ms slowest answer: the 2 ms floor; 8 x p99 + one query + 10 ms.
        let (q, c) = sized_deadlines(0.0002, 0.0005, 8);
        assert_eq!(q, 0.002);
        assert!((c - (8.0 * 0.0002 + 0.002 + 0.01)).abs() < 1e-12);
        let (q, c) = sized_deadlines(0.002, 0.004, 8);
        assert!((q - 0.012).abs() < 1e-12);
        assert!((c - (8.0 * 0.002 + 0.012 + 0.01)).abs() < 1e-12);
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.5), 2.0);
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.99), 4.0);
    }

    #[test]
    fn values_are_parsed_in_order_bool_int_float_text() {
        assert_eq!(parse_value("true", false), ParamValue::Bool(true));
        assert_eq!(parse_value("-3", false), ParamValue::Int(-3));
        assert_eq!(parse_value("2.5", false), ParamValue::Float(2.5));
        assert_eq!(
            parse_value("conformal:0.01", false),
            ParamValue::Text("conformal:0.01".into())
        );
        assert_eq!(parse_value("5", true), ParamValue::Text("5".into()));
    }

    #[test]
    fn the_table_names_every_field() {
        let s = GuardStatus {
            active_policy: "pp".into(),
            backup_policy: None,
            mode: GuardMode::MinimumRisk,
            cycles: 7,
            fallback_count: 1,
            late_plans: 2,
            clamped_commands: 3,
            tc_estimate_s: 0.0312,
            estimator: "influence".into(),
            query_deadline_s: 0.012,
            cycle_deadline_s: 0.0251,
            answer_bound_s: 0.004,
        };
        let t = status_table(&s);
        for needle in [
            "active policy     pp",
            "minimum-risk",
            "31.20 ms",
            "influence",
            "query deadline    12.00 ms (answer-time bound 4.000 ms)",
            "cycle deadline    25.10 ms",
        ] {
            assert!(t.contains(needle), "{needle:?} not in\n{t}");
        }
        let t = GuardTelemetry {
            mode: 9,
            ..Default::default()
        };
        assert!(telemetry_line(&t).contains("mode ?"));
        assert_eq!(telemetry_json(&t)["mode"], 9);
    }
}
