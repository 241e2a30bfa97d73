//! The live model-mismatch alarm on the deterministic plant (issue 17, item 3): it fires when
//! the plant's steering lag slows mid-run and stays quiet on a plant that matches the model,
//! with sensor noise.

use guard::model_monitor::{Mismatch, MismatchKind, ModelMonitor, MonitorConfig, MonitoredModel};
use plant::sim::{InitialState, Plant, PlantConfig, SensorNoise};
use plant::vehicle::VehicleParams;

const T_A_S: f64 = 0.02;

/// Drives the prius at 10 m/s with seeded steering steps for `duration_s`, the guard's
/// monitor observing at 25 Hz (commands at 100 Hz). At `change_at_s`, the plant's K_delta
/// becomes `k_after`. Returns (time of the first alarm after the change, alarms before it).
fn run(
    change_at_s: f64,
    k_after: f64,
    duration_s: f64,
    cfg: MonitorConfig,
) -> (Option<f64>, usize) {
    let noise = SensorNoise {
        steering_rad: 0.002,
        yaw_rate_radps: 0.003,
        speed_mps: 0.05,
        ..SensorNoise::default()
    };
    let pcfg = PlantConfig {
        t_a_s: T_A_S,
        noise,
        seed: 4,
        ..PlantConfig::default()
    };
    let v = VehicleParams::prius();
    let mut plant = Plant::new(
        v,
        pcfg,
        InitialState {
            speed_mps: 10.0,
            ..Default::default()
        },
    )
    .unwrap();
    let model = MonitoredModel {
        t_a_s: T_A_S,
        k_delta_per_s: v.k_delta_per_s,
        wheelbase_over_c_r_m: v.wheelbase_m() / v.c_r,
    };
    let mut mon = ModelMonitor::new(cfg, model);
    let mut sent: Vec<(u64, f64)> = Vec::new();
    let (mut first, mut early) = (None, 0);
    let mut changed = false;
    for i in 0..(duration_s * 100.0) as u64 {
        let t_ns = i * 10_000_000;
        let t = t_ns as f64 * 1e-9;
        plant.advance_to(t_ns).unwrap();
        if !changed && t >= change_at_s {
            plant.set_k_delta_per_s(k_after).unwrap();
            changed = true;
        }
        let s = plant.measure();
        // Steps of 0.02-0.04 rad every 0.7 s, seeded by the step index.
        let j = (t / 0.7) as u64;
        let u = [0.02, -0.03, 0.04, -0.01, 0.03, -0.04, 0.01][(j % 7) as usize];
        plant.send_command(u, 0.5 * (10.0 - s.speed_mps)).unwrap();
        sent.push((t_ns, u));
        if i % 4 == 0 {
            let history = |at: u64| {
                sent.iter()
                    .rev()
                    .find(|(ts, _)| *ts <= at)
                    .map(|(_, u)| *u)
                    .or(Some(0.0))
            };
            let st = mon.observe(
                t_ns,
                s.steering_actual_rad,
                s.speed_mps,
                s.yaw_rate_radps,
                &history,
            );
            if let Some(MismatchKind(kind)) = st.raised {
                if t < change_at_s {
                    early += 1;
                } else if first.is_none() {
                    assert_eq!(kind, Mismatch::Steering, "{st:?}");
                    first = Some(t - change_at_s);
                }
            }
        }
    }
    (first, early)
}

#[test]
fn the_alarm_fires_when_the_steering_lag_slows_and_not_before() {
    let (first, early) = run(15.0, 12.0, 25.0, MonitorConfig::default());
    assert_eq!(early, 0, "alarm before the change");
    let after = first.expect("no alarm after K_delta went from 30 to 12 1/s");
    assert!(after < 3.0, "alarm {after} s after the change");
    eprintln!("K_delta 30 -> 12 1/s: alarm {after:.2} s after the change");
}

#[test]
fn the_alarm_stays_quiet_on_a_matching_plant() {
    let (first, early) = run(1e9, 30.0, 40.0, MonitorConfig::default());
    assert_eq!((first, early), (None, 0));
}
