//! The dynamic single-track model against closed forms and the kinematic model (issue part 5).

use plant::dynamics::{tire_forces, DynamicState};
use plant::kinematic::{self, KinematicState};
use plant::sim::{InitialState, Plant, PlantConfig, PlantState};
use plant::vehicle::{VehicleParams, GRAVITY_MPS2};

fn plant(v: VehicleParams, speed_mps: f64, steering_rad: f64) -> Plant {
    Plant::new(
        v,
        PlantConfig::default(),
        InitialState {
            speed_mps,
            steering_rad,
            ..Default::default()
        },
    )
    .unwrap()
}

/// Holds the forward speed with a proportional loop (compensating drag) for `t_s`, calling
/// `each` after every 10 ms.
fn hold(
    p: &mut Plant,
    steering_rad: f64,
    speed_mps: f64,
    t_s: f64,
    mut each: impl FnMut(&PlantState),
) {
    let steps = (t_s / 0.01).round() as usize;
    for _ in 0..steps {
        let v = p.state().vx_mps;
        p.send_command(steering_rad, 2.0 * (speed_mps - v)).unwrap();
        p.advance(0.01).unwrap();
        each(&p.state());
    }
}

fn dynamic_state(s: &PlantState) -> DynamicState {
    DynamicState {
        x_m: s.x_m,
        y_m: s.y_m,
        yaw_rad: s.yaw_rad,
        vx_mps: s.vx_mps,
        vy_mps: s.vy_mps,
        yaw_rate_radps: s.yaw_rate_radps,
        delta_a_rad: s.steering_actual_rad,
    }
}

/// Understeer gradient of the linearised model, rad per m/s^2.
fn understeer_gradient(v: &VehicleParams) -> f64 {
    let (fz_f, fz_r) = v.static_axle_loads_n();
    let c_f = v.mu * fz_f * v.front_tire.normalised_cornering_stiffness_per_rad();
    let c_r = v.mu * fz_r * v.rear_tire.normalised_cornering_stiffness_per_rad();
    v.mass_kg / v.wheelbase_m() * (v.lr_m / c_f - v.lf_m / c_r)
}

#[test]
fn steady_cornering_matches_linear_bicycle_closed_form() {
    // At low lateral acceleration the tyres are linear, and the steady yaw rate is
    // r = v tan(delta) / (L + K_us v^2) (Rajamani eq. 3.27 with the Pacejka slope B C D mu F_z).
    for v in [VehicleParams::prius(), VehicleParams::race_car()] {
        for &(speed, delta) in &[(5.0, 0.05), (10.0, 0.02), (15.0, 0.01)] {
            let mut p = plant(v, speed, 0.0);
            hold(&mut p, delta, speed, 15.0, |_| {});
            let s = p.state();
            let k_us = understeer_gradient(&v);
            let expected =
                s.vx_mps * f64::tan(delta) / (v.wheelbase_m() + k_us * s.vx_mps * s.vx_mps);
            let ay = s.vx_mps * s.yaw_rate_radps;
            assert!(
                ay < 0.1 * v.mu * GRAVITY_MPS2,
                "not in the linear range: {ay}"
            );
            let rel = (s.yaw_rate_radps - expected).abs() / expected;
            assert!(
                rel < 5e-3,
                "v={speed} delta={delta}: r {} vs {expected} ({rel})",
                s.yaw_rate_radps
            );
        }
    }
}

#[test]
fn low_speed_path_matches_kinematic_model() {
    // The dynamic model's rear axle follows Eq. (1)'s path at low speed and lateral
    // acceleration, in the blended (2 m/s), edge (3 m/s) and dynamic (5 m/s) ranges.
    let v = VehicleParams::prius();
    let kp = v.kinematic_params();
    let k_us = understeer_gradient(&v);
    for &speed in &[1.5, 2.5, 4.0] {
        let delta = 0.1;
        let mut p = Plant::new(
            v,
            PlantConfig::default(),
            InitialState {
                speed_mps: speed,
                steering_rad: delta,
                ..Default::default()
            },
        )
        .unwrap();
        // Rear axle starts lr behind the centre of mass, on the x axis.
        let mut k = KinematicState {
            x_m: -v.lr_m,
            y_m: 0.0,
            yaw_rad: 0.0,
            v_mps: speed,
            delta_a_rad: delta,
        };
        let mut max_err: f64 = 0.0;
        let mut travelled = 0.0;
        for _ in 0..1000 {
            // Pure drive force equal to the resistances, so both models hold the speed.
            let s = p.state();
            let resist = v.drag_per_m * s.vx_mps * s.vx_mps
                + v.rolling_resistance_mps2 * (s.vx_mps / 0.2).tanh();
            p.send_command(delta, resist + 2.0 * (speed - s.vx_mps))
                .unwrap();
            p.advance(0.01).unwrap();
            k = kinematic::step_with_lag(&kp, &k, delta, 0.0, 0.01);
            travelled += speed * 0.01;
            let s = p.state();
            let rear = (
                s.x_m - v.lr_m * s.yaw_rad.cos(),
                s.y_m - v.lr_m * s.yaw_rad.sin(),
            );
            max_err = max_err.max((rear.0 - k.x_m).hypot(rear.1 - k.y_m));
        }
        // What separates them is the understeer: the yaw rates differ by the factor
        // 1 + K_us v^2 / L (0.1% to 0.6% here), which drifts the paths apart along the way.
        let understeer_share = k_us * speed * speed / v.wheelbase_m();
        let allowed = 2.0 * understeer_share * travelled + 0.02;
        assert!(
            max_err < allowed,
            "v={speed}: {max_err} m over {travelled} m (allowed {allowed})"
        );
    }
}

#[test]
fn slides_when_asked_for_more_than_friction() {
    // 20 m/s with 0.3 rad asks for v^2 tan(delta) / L = 45 m/s^2 of a 8.8 m/s^2 car.
    let v = VehicleParams::prius();
    let (speed, delta) = (20.0, 0.3);
    let mut p = plant(v, speed, 0.0);
    // Largest acceleration of the centre of mass in the world frame (finite differences).
    let mut max_accel: f64 = 0.0;
    let mut prev: Option<(f64, f64)> = None;
    hold(&mut p, delta, speed, 8.0, |s| {
        let (sin_y, cos_y) = s.yaw_rad.sin_cos();
        let vel = (
            s.vx_mps * cos_y - s.vy_mps * sin_y,
            s.vx_mps * sin_y + s.vy_mps * cos_y,
        );
        if let Some(pv) = prev {
            max_accel = max_accel.max((vel.0 - pv.0).hypot(vel.1 - pv.1) / 0.01);
        }
        prev = Some(vel);
    });
    let s = p.state();
    let steady_ay = s.speed_mps * s.yaw_rate_radps;
    let f = tire_forces(&v, &dynamic_state(&s), s.applied_accel_mps2);
    let path_radius = s.speed_mps / s.yaw_rate_radps;
    let kinematic_radius = v.wheelbase_m() / delta.tan();
    // The front axle is past its force peak: it slides.
    assert!(f.alpha_front_rad > v.front_tire.peak_slip_rad(), "{f:?}");
    assert!(
        path_radius > 3.0 * kinematic_radius,
        "{path_radius} vs {kinematic_radius}"
    );
    // The path is friction-limited, not kinematic: the tyres never transmit more than mu g
    // (plus drag and rolling resistance, which are not tyre forces), and the steady cornering
    // runs close to that limit.
    let mu_g = v.mu * GRAVITY_MPS2;
    let resist = v.drag_per_m * speed * speed + v.rolling_resistance_mps2;
    assert!(
        max_accel <= mu_g + resist + 0.05,
        "max acceleration {max_accel}"
    );
    assert!(
        steady_ay > 0.8 * mu_g && steady_ay <= mu_g,
        "steady lateral accel {steady_ay}"
    );
}

#[test]
fn less_friction_wider_path() {
    // Same demand at the limit, lower mu: a wider path and a larger slip angle.
    let run = |mu: f64| {
        let mut v = VehicleParams::race_car();
        v.mu = mu;
        let mut p = plant(v, 25.0, 0.0);
        hold(&mut p, 0.15, 25.0, 8.0, |_| {});
        let s = p.state();
        (
            s.speed_mps / s.yaw_rate_radps,
            tire_forces(&v, &dynamic_state(&s), 0.0).alpha_front_rad,
        )
    };
    let (r_dry, a_dry) = run(1.6);
    let (r_wet, a_wet) = run(0.6);
    assert!(r_wet > 1.5 * r_dry, "{r_wet} vs {r_dry}");
    assert!(a_wet > a_dry, "{a_wet} vs {a_dry}");
}

#[test]
fn standstill_and_braking_stay_finite_and_non_negative() {
    for v in [VehicleParams::prius(), VehicleParams::race_car()] {
        // From rest: full lock, full throttle, then full brake to rest and beyond.
        let mut p = plant(v, 0.0, 0.0);
        let phases = [
            (v.steering_max_rad, v.accel_max_mps2, 3.0),
            (-v.steering_max_rad, -v.brake_max_mps2, 4.0),
            (0.0, -v.brake_max_mps2, 1.0),
            (0.2, 0.0, 1.0),
        ];
        for (steer, accel, t) in phases {
            p.send_command(steer, accel).unwrap();
            for _ in 0..(t * 1000.0) as usize {
                p.advance(0.001).unwrap();
                let s = p.state();
                for x in [
                    s.x_m,
                    s.y_m,
                    s.yaw_rad,
                    s.speed_mps,
                    s.vx_mps,
                    s.vy_mps,
                    s.yaw_rate_radps,
                    s.slip_angle_rad,
                ] {
                    assert!(x.is_finite(), "{s:?}");
                }
                assert!(s.vx_mps >= 0.0);
            }
        }
        let s = p.state();
        assert_eq!(s.vx_mps, 0.0, "braked to rest and held: {s:?}");
        assert!(s.speed_mps < 1e-6 && s.yaw_rate_radps.abs() < 1e-6, "{s:?}");
    }
}

#[test]
fn steering_lag_rate_limit_binds_on_large_steps() {
    // K (delta - delta_a) at a 0.5 rad step is 15 rad/s, above the Prius' 1.5 rad/s limit:
    // the wheel moves at the limit rate.
    let v = VehicleParams::prius();
    let mut p = plant(v, 10.0, 0.0);
    p.send_command(0.5, 0.0).unwrap();
    p.advance(0.1).unwrap();
    let d = p.state().steering_actual_rad;
    assert!((d - 0.1 * v.steering_rate_max_radps).abs() < 1e-9, "{d}");
}

/// A plain driver: pure pursuit on the centre line and a speed profile that keeps the lateral
/// acceleration at `grip_share` of the limit, braking in time for what lies ahead.
fn drive_one_lap(
    track: &plant::track::Track,
    v: VehicleParams,
    top_speed_mps: f64,
    grip_share: f64,
) -> (plant::record::Summary, f64) {
    use plant::events::EventConfig;
    use plant::record::Recorder;
    let cfg = PlantConfig {
        t_a_s: 0.02,
        ..Default::default()
    };
    let mut p = Plant::new(v, cfg, InitialState::on_track(track, 0.0, 10.0)).unwrap();
    let mut rec = Recorder::<Vec<u8>>::new(EventConfig::default(), None)
        .unwrap()
        .with_vehicle(&v);
    let ay_max = grip_share * v.max_lateral_accel_mps2();
    let decel = 0.6 * v.brake_max_mps2.min(v.max_lateral_accel_mps2());
    let mut max_ay: f64 = 0.0;
    for _ in 0..30_000 {
        let s = p.state();
        let pr = track.project(s.x_m, s.y_m, s.yaw_rad);
        let mut target = top_speed_mps;
        let mut d = 0.0;
        while d < 400.0 {
            let k = track.curvature_at(pr.s_m + d).abs().max(1e-6);
            target = target.min((ay_max / k + 2.0 * decel * d).sqrt());
            d += 2.0;
        }
        let lookahead = (0.5 * s.speed_mps).max(4.0);
        let (tx, ty, _) = track.point_at(pr.s_m + lookahead);
        let bearing = plant::track::wrap_angle_rad((ty - s.y_m).atan2(tx - s.x_m) - s.yaw_rad);
        let dist = (tx - s.x_m).hypot(ty - s.y_m);
        let steer = (2.0 * v.wheelbase_m() * bearing.sin() / dist).atan();
        p.send_command(steer, 2.0 * (target - s.vx_mps)).unwrap();
        p.advance(0.01).unwrap();
        let s = p.state();
        max_ay = max_ay.max((s.speed_mps * s.yaw_rate_radps).abs());
        rec.step(track, &s).unwrap();
        if rec.detector().laps() >= 1 {
            break;
        }
    }
    (rec.finish().unwrap(), max_ay)
}

#[test]
fn race_car_laps_modena_fast_and_at_the_friction_limit() {
    // The paper's high-speed closed-track setting: the preset must be drivable near 75 m/s
    // and corner at the friction limit without spinning, under a plain driver with t_a.
    let track = plant::track::Track::builtin("modena_2019").unwrap();
    let v = VehicleParams::race_car();
    let (s, max_ay) = drive_one_lap(&track, v, 75.0, 0.85);
    assert_eq!(s.laps_completed, 1, "{s:?}");
    assert_eq!(
        (s.off_track_events, s.loss_of_control_events),
        (0, 0),
        "{s:?}"
    );
    assert!(s.max_speed_mps > 60.0, "top speed {}", s.max_speed_mps);
    assert!(
        max_ay > 0.8 * v.max_lateral_accel_mps2(),
        "lateral accel {max_ay}"
    );
    assert!(
        s.max_abs_slip_angle_rad < 0.1,
        "{}",
        s.max_abs_slip_angle_rad
    );
    eprintln!(
        "race car on Modena: lap {:.2} s, top speed {:.1} m/s, max lateral accel {:.1} m/s^2, max |slip| {:.3} rad",
        s.lap_times_s[0], s.max_speed_mps, max_ay, s.max_abs_slip_angle_rad
    );
}
