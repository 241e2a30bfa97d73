//! `guard identify` on logs of the bundled plant with known parameters (issue 17): presets and
//! seeded random vehicles, with sensor noise and quantisation, must be identified within the
//! stated tolerances (t_a within one sample period, K_delta within 5 %); a log that does not
//! excite the steering is refused.

use guard::config::RunConfig;
use guard::identify::{identify, DriveLog, Identification, IdentifyOptions, Outcome};
use plant::manoeuvre::{self, Manoeuvre};
use plant::sim::{PlantConfig, SensorNoise};
use plant::vehicle::VehicleParams;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const NOISE: SensorNoise = SensorNoise {
    position_m: 0.0,
    yaw_rad: 0.0,
    speed_mps: 0.05,
    lateral_velocity_mps: 0.0,
    yaw_rate_radps: 0.003,
    steering_rad: 0.002,
};

fn log_of(vehicle: VehicleParams, t_a_s: f64, seed: u64, m: &Manoeuvre) -> DriveLog {
    let cfg = PlantConfig {
        t_a_s,
        noise: NOISE,
        seed,
        ..PlantConfig::default()
    };
    let samples = manoeuvre::run(vehicle, cfg, m).unwrap();
    DriveLog::parse(&manoeuvre::to_csv(&samples)).unwrap()
}

fn quick() -> Manoeuvre {
    Manoeuvre {
        quantisation_rad: 0.001,
        ..Manoeuvre::default()
    }
}

fn fitted(o: &Outcome<guard::identify::Estimate>, what: &str, id: &Identification) -> f64 {
    match o {
        Outcome::Fitted(e) => {
            assert!(e.lo <= e.value && e.value <= e.hi, "{what}: {e:?}");
            e.value
        }
        Outcome::Refused(r) => panic!("{what} refused: {r}\n{}", id.report()),
    }
}

/// Checks the lag figures against the plant's; returns (t_a error s, K relative error).
fn check_lag(v: &VehicleParams, t_a_s: f64, id: &Identification) -> (f64, f64) {
    let f = id.steering.as_ref().unwrap_or_else(|e| panic!("{e}"));
    let ta = fitted(&f.t_a_s, "t_a", id);
    let k = fitted(&f.k_delta_per_s, "K_delta", id);
    let (ta_err, k_err) = (ta - t_a_s, k / v.k_delta_per_s - 1.0);
    assert!(
        ta_err.abs() < id.sample_period_s,
        "t_a {ta} vs {t_a_s}\n{}",
        id.report()
    );
    assert!(
        k_err.abs() < 0.05,
        "K {k} vs {}\n{}",
        v.k_delta_per_s,
        id.report()
    );
    (ta_err, k_err)
}

#[test]
fn presets_are_identified_within_tolerance() {
    for (name, t_a) in [("prius", 0.02), ("race_car", 0.035), ("kinematic", 0.0)] {
        let v = VehicleParams::preset(name).unwrap();
        let log = log_of(v, t_a, 3, &quick());
        let id = identify(&log, &IdentifyOptions::default());
        eprintln!("{name}:\n{}", id.report());
        check_lag(&v, t_a, &id);
        let f = id.steering.as_ref().unwrap();
        let smax = fitted(&f.steering_max_rad, "steering_max", &id);
        assert!((smax - v.steering_max_rad).abs() < 0.01, "{smax}");
        if name == "kinematic" {
            // 100 rad/s never binds: reported as not reached, not invented.
            assert!(matches!(f.steering_rate_max_radps, Outcome::Refused(_)));
        } else {
            let r = fitted(&f.steering_rate_max_radps, "rate", &id);
            assert!((r / v.steering_rate_max_radps - 1.0).abs() < 0.05, "{r}");
        }
    }
}

#[test]
fn presets_yaw_gain_over_speed_matches_the_single_track_closed_form() {
    // Linear single-track understeer gradient (Gillespie Eq. 6-19) with the Pacejka cornering
    // stiffness mu F_z B C D of each axle: K_us = (1/g) (1/(mu BCD_f) - 1/(mu BCD_r)).
    for name in ["prius", "race_car", "kinematic"] {
        let v = VehicleParams::preset(name).unwrap();
        let k_us = if name == "kinematic" {
            0.0
        } else {
            let c = |t: plant::vehicle::Pacejka| v.mu * t.normalised_cornering_stiffness_per_rad();
            (1.0 / c(v.front_tire) - 1.0 / c(v.rear_tire)) / plant::vehicle::GRAVITY_MPS2
        };
        let l = v.wheelbase_m() / v.c_r;
        let log = log_of(v, 0.02, 5, &quick());
        let id = identify(&log, &IdentifyOptions::default());
        let y = id.yaw.as_ref().unwrap_or_else(|e| panic!("{name}: {e}"));
        let us = fitted(&y.understeer_rad_per_mps2, "understeer", &id);
        // 2e-4 rad/(m/s^2) is 1.7 % of the yaw gain at 16 m/s, the manoeuvre's top speed.
        assert!(
            (us - k_us).abs() < 2e-4,
            "{name}: K_us {us} vs {k_us}\n{}",
            id.report()
        );
        let vr = y.reference_speed_mps;
        let want = l + k_us * vr * vr;
        let got = y.l_at_reference_m.value;
        assert!(
            (got / want - 1.0).abs() < 0.01,
            "{name}: L/C_r at {vr} m/s {got} vs {want}"
        );
    }
}

#[test]
fn seeded_random_vehicles_are_identified_within_tolerance() {
    let m = Manoeuvre {
        speeds_mps: vec![8.0, 14.0],
        steps_per_speed: 8,
        quantisation_rad: 0.001,
        ..Manoeuvre::default()
    };
    let opts = IdentifyOptions {
        bootstrap: 20,
        ..IdentifyOptions::default()
    };
    let mut worst = (0.0f64, 0.0f64);
    for seed in 0..4u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
        let mut v = VehicleParams::prius();
        v.k_delta_per_s = rng.random_range(10.0..60.0);
        v.steering_rate_max_radps = rng.random_range(1.0..4.0);
        v.steering_max_rad = rng.random_range(0.35..0.65);
        let t_a = rng.random_range(0.0..0.08);
        let id = identify(
            &log_of(v, t_a, seed, &Manoeuvre { seed, ..m.clone() }),
            &opts,
        );
        let (e_ta, e_k) = check_lag(&v, t_a, &id);
        worst = (worst.0.max(e_ta.abs()), worst.1.max(e_k.abs()));
        let f = id.steering.as_ref().unwrap();
        let r = fitted(&f.steering_rate_max_radps, "rate", &id);
        assert!(
            (r / v.steering_rate_max_radps - 1.0).abs() < 0.05,
            "{r} vs {}",
            v.steering_rate_max_radps
        );
        let s = fitted(&f.steering_max_rad, "angle", &id);
        assert!(
            (s - v.steering_max_rad).abs() < 0.01,
            "{s} vs {}",
            v.steering_max_rad
        );
    }
    eprintln!(
        "worst |t_a error| {:.4} s, worst |K_delta error| {:.2} %",
        worst.0,
        100.0 * worst.1
    );
}

/// A log of the prius driven with `steer(t)` at 10 m/s for `duration_s`.
fn log_driven(steer: impl Fn(f64) -> f64, duration_s: f64) -> DriveLog {
    let cfg = PlantConfig {
        t_a_s: 0.02,
        noise: NOISE,
        seed: 9,
        ..PlantConfig::default()
    };
    let init = plant::sim::InitialState {
        speed_mps: 10.0,
        ..Default::default()
    };
    let mut p = plant::sim::Plant::new(VehicleParams::prius(), cfg, init).unwrap();
    let mut csv = String::from(plant::manoeuvre::CSV_HEADER);
    csv.push('\n');
    for i in 0..(duration_s * 100.0) as u64 {
        let t = i as f64 * 0.01;
        p.advance_to(i * 10_000_000).unwrap();
        let s = p.measure();
        let u = steer(t);
        p.send_command(u, 0.5 * (10.0 - s.speed_mps)).unwrap();
        csv.push_str(&format!(
            "{t},{u},{},{},{}\n",
            s.steering_actual_rad, s.speed_mps, s.yaw_rate_radps
        ));
    }
    DriveLog::parse(&csv).unwrap()
}

#[test]
fn a_log_without_excitation_is_refused_not_fitted() {
    // Straight ahead: nothing to fit.
    let id = identify(&log_driven(|_| 0.0, 20.0), &IdentifyOptions::default());
    let e = id.steering.as_ref().unwrap_err();
    assert!(e.contains("not enough excitation"), "{e}");
    assert!(id
        .config_fragment()
        .contains("# t_a_s: not enough excitation"));
    // A slow, small weave (0.1 Hz, 3 mrad, noise 2 mrad): the lag hides in the noise.
    let id = identify(
        &log_driven(|t| 0.003 * (0.2 * std::f64::consts::PI * t).sin(), 20.0),
        &IdentifyOptions::default(),
    );
    match &id.steering {
        Err(e) => assert!(e.contains("not enough excitation"), "{e}"),
        Ok(f) => {
            assert!(
                matches!(f.k_delta_per_s, Outcome::Refused(_)),
                "{}",
                id.report()
            );
            assert!(matches!(f.t_a_s, Outcome::Refused(_)), "{}", id.report());
        }
    }
    // The same with steps identifies (so the refusals above are about the excitation).
    let id = identify(
        &log_driven(
            |t| {
                if ((t / 1.5) as u64).is_multiple_of(2) {
                    0.03
                } else {
                    -0.02
                }
            },
            20.0,
        ),
        &IdentifyOptions::default(),
    );
    check_lag(&VehicleParams::prius(), 0.02, &id);
}

#[test]
fn the_fragment_is_read_by_the_guards_config_loader_with_the_fitted_values() {
    let v = VehicleParams::prius();
    let log = log_of(v, 0.02, 3, &quick());
    let opts = IdentifyOptions {
        wheelbase_m: Some(2.7),
        bootstrap: 10,
        ..IdentifyOptions::default()
    };
    let id = identify(&log, &opts);
    let text = id.config_fragment();
    let cfg = RunConfig::from_toml_str(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
    let f = id.steering.as_ref().unwrap();
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-4 * b.abs().max(1e-3);
    assert!(
        close(cfg.guard.t_a_s, f.t_a_s.fitted().unwrap().value),
        "{text}"
    );
    assert!(
        close(
            cfg.guard.model.k_delta_per_s,
            f.k_delta_per_s.fitted().unwrap().value
        ),
        "{text}"
    );
    assert!(
        close(
            cfg.guard.steering_max_rad,
            f.steering_max_rad.fitted().unwrap().value
        ),
        "{text}"
    );
    assert!(
        close(
            cfg.guard.steering_rate_max_radps,
            f.steering_rate_max_radps.fitted().unwrap().value
        ),
        "{text}"
    );
    assert_eq!(cfg.guard.model.wheelbase_m, 2.7);
    let y = id.yaw.as_ref().unwrap();
    assert!(
        close(
            cfg.guard.model.wheelbase_m / cfg.guard.model.c_r,
            y.l_at_reference_m.value
        ),
        "{text}"
    );
    // Everything else keeps the guard's defaults.
    assert_eq!(cfg.guard.dt_s, guard::core::GuardConfig::default().dt_s);
}

/// How much data is enough (docs/identify.md, "Excitation"): the manoeuvre with 1 to 8 steps
/// per speed on seeded random vehicles. Prints, per length, how many of the runs identified
/// t_a and K_delta (the rest refused), and the worst errors of those that did. Run with
/// `cargo test --release -p guard --test identify how_much_data -- --ignored --nocapture`.
#[test]
#[ignore = "a measurement (about a minute in release), not a check"]
fn how_much_data_is_enough() {
    let seeds = 8u64;
    println!("| steps per speed | log length (s) | identified | worst t_a error (ms) | worst K_delta error (%) |");
    println!("| ---: | ---: | ---: | ---: | ---: |");
    for steps in [1usize, 2, 4, 8] {
        let (mut ok, mut w_ta, mut w_k, mut len) = (0, 0.0f64, 0.0f64, 0.0);
        for seed in 0..seeds {
            let mut rng = ChaCha8Rng::seed_from_u64(5000 + seed);
            let mut v = VehicleParams::prius();
            v.k_delta_per_s = rng.random_range(10.0..60.0);
            v.steering_rate_max_radps = rng.random_range(1.0..4.0);
            let t_a = rng.random_range(0.0..0.08);
            let m = Manoeuvre {
                lock_speed_mps: 0.0,
                speeds_mps: vec![8.0, 14.0],
                steps_per_speed: steps,
                quantisation_rad: 0.001,
                seed,
                ..Manoeuvre::default()
            };
            len = manoeuvre::duration_s(&m);
            let id = identify(&log_of(v, t_a, seed, &m), &IdentifyOptions::default());
            if let Ok(f) = &id.steering {
                if let (Some(a), Some(k)) = (f.t_a_s.fitted(), f.k_delta_per_s.fitted()) {
                    ok += 1;
                    w_ta = w_ta.max((a.value - t_a).abs());
                    w_k = w_k.max((k.value / v.k_delta_per_s - 1.0).abs());
                }
            }
        }
        println!(
            "| {steps} | {len:.0} | {ok} / {seeds} | {:.1} | {:.1} |",
            1e3 * w_ta,
            100.0 * w_k
        );
    }
}
