//! Vehicle parameters and presets.
//!
//! A [`VehicleParams`] describes either the dynamic single-track model of
//! [`crate::dynamics`] (Pacejka tyres, friction, low-speed blend to a kinematic model) or,
//! with [`ModelKind::Kinematic`], exactly the paper's Eq. (1) (see [`crate::kinematic`]).
//! Every preset derives the guard's prediction model with [`VehicleParams::kinematic`].

use serde::{Deserialize, Serialize};

use crate::kinematic::KinematicParams;

/// Gravity, m/s^2: the one value of the workspace (the plant's dynamics, the vehicle's friction
/// limit and the guard's envelope all use this constant, so `mu g` means the same number on
/// both sides of the IPC boundary).
pub const GRAVITY_MPS2: f64 = 9.81;

/// Which equations the simulator integrates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// Dynamic single-track model ([`crate::dynamics`]).
    Dynamic,
    /// The paper's Eq. (1) with steering lag ([`crate::kinematic::step_with_lag`]).
    Kinematic,
}

/// Pacejka magic formula for lateral force, normalised by the friction-limited load:
/// `F_y = mu F_z D sin(C atan(B alpha - E (B alpha - atan(B alpha))))`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pacejka {
    /// Stiffness factor, 1/rad.
    pub b: f64,
    /// Shape factor.
    pub c: f64,
    /// Peak factor (the peak force is `D mu F_z`).
    pub d: f64,
    /// Curvature factor.
    pub e: f64,
}

impl Pacejka {
    /// Normalised lateral force `F_y / (mu F_z)` at slip angle `alpha_rad`.
    pub fn normalised_force(&self, alpha_rad: f64) -> f64 {
        let ba = self.b * alpha_rad;
        self.d * (self.c * (ba - self.e * (ba - ba.atan())).atan()).sin()
    }

    /// Cornering stiffness per unit friction-limited load, `dF_y/dalpha / (mu F_z)` at 0, 1/rad.
    pub fn normalised_cornering_stiffness_per_rad(&self) -> f64 {
        self.b * self.c * self.d
    }

    /// Slip angle of the peak force, rad (found numerically; the formula has no closed form
    /// for `E != 0`).
    pub fn peak_slip_rad(&self) -> f64 {
        // Golden-section search on (0, 1.2 rad): the magic formula rises to one peak there
        // for any sensible B, C, E.
        let (mut lo, mut hi) = (0.0_f64, 1.2_f64);
        let g = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..80 {
            let a = hi - g * (hi - lo);
            let b = lo + g * (hi - lo);
            if self.normalised_force(a) < self.normalised_force(b) {
                lo = a;
            } else {
                hi = b;
            }
        }
        0.5 * (lo + hi)
    }

    /// The slip angle on the rising branch of the curve at which the normalised force is `f`:
    /// 0 for `f <= 0`, the peak slip for `f >= D` (bisection; the force rises monotonically
    /// from 0 to its peak).
    pub fn slip_for_normalised_force_rad(&self, f: f64) -> f64 {
        let peak = self.peak_slip_rad();
        if f.is_nan() || f <= 0.0 {
            return 0.0;
        }
        if f >= self.d {
            return peak;
        }
        let (mut lo, mut hi) = (0.0_f64, peak);
        for _ in 0..80 {
            let mid = 0.5 * (lo + hi);
            if self.normalised_force(mid) < f {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }
}

/// Physical parameters of the simulated vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    pub model: ModelKind,
    pub mass_kg: f64,
    /// Yaw moment of inertia about the centre of mass.
    pub yaw_inertia_kgm2: f64,
    /// Centre of mass to front axle.
    pub lf_m: f64,
    /// Centre of mass to rear axle.
    pub lr_m: f64,
    /// The paper's `C_r` in `kappa = tan(delta_a) C_r / L` (Eq. 1); only the kinematic model
    /// and the derived guard model use it.
    pub c_r: f64,
    pub front_tire: Pacejka,
    pub rear_tire: Pacejka,
    /// Tyre-road friction coefficient.
    pub mu: f64,
    /// Road-wheel steering angle limit (symmetric).
    pub steering_max_rad: f64,
    /// Road-wheel steering rate limit of the actuator.
    pub steering_rate_max_radps: f64,
    /// Inverse time constant of the steering lag (paper: 30 1/s).
    pub k_delta_per_s: f64,
    /// Largest commanded acceleration the powertrain delivers.
    pub accel_max_mps2: f64,
    /// Largest commanded deceleration (a positive number).
    pub brake_max_mps2: f64,
    /// Aerodynamic drag as a deceleration per speed squared, `a_drag = c v^2`, 1/m.
    pub drag_per_m: f64,
    /// Rolling resistance as a deceleration while moving.
    pub rolling_resistance_mps2: f64,
    /// Below this forward speed the model is purely kinematic.
    pub blend_speed_low_mps: f64,
    /// Above this forward speed the model is purely dynamic; in between it is blended smoothly.
    pub blend_speed_high_mps: f64,
}

/// A parameter is out of range; `field` is the scenario/serde name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("vehicle.{field}: {reason}")]
pub struct VehicleError {
    pub field: String,
    pub reason: String,
}

/// The preset names accepted by [`VehicleParams::preset`].
pub const PRESET_NAMES: &[&str] = &["prius", "race_car", "kinematic"];

impl VehicleParams {
    /// A Toyota-Prius-like road car: 1.5 t, 2.7 m wheelbase, front-heavy, understeering (rear
    /// tyres stiffer per unit load, and 5% more rear grip so the front saturates first at the
    /// limit), road-car steering rate.
    pub fn prius() -> Self {
        Self {
            model: ModelKind::Dynamic,
            mass_kg: 1500.0,
            yaw_inertia_kgm2: 2400.0,
            lf_m: 1.08,
            lr_m: 1.62,
            c_r: 1.0,
            front_tire: Pacejka {
                b: 10.0,
                c: 1.9,
                d: 1.0,
                e: 0.97,
            },
            rear_tire: Pacejka {
                b: 12.0,
                c: 1.9,
                d: 1.05,
                e: 0.97,
            },
            mu: 0.9,
            steering_max_rad: 0.6,
            steering_rate_max_radps: 1.5,
            k_delta_per_s: 30.0,
            accel_max_mps2: 3.0,
            brake_max_mps2: 8.0,
            // 0.5 rho C_d A / m = 0.5 * 1.2 * 0.25 * 2.2 / 1500.
            drag_per_m: 2.2e-4,
            rolling_resistance_mps2: 0.15,
            blend_speed_low_mps: 1.0,
            blend_speed_high_mps: 3.0,
        }
    }

    /// A light race car for the paper's high-speed closed-track run (up to about 75 m/s on the
    /// straights, cornering at the friction limit `mu g` = 15.7 m/s^2, no downforce). Wider
    /// rear tyres (stiffer, 10% more grip) make it understeer at the limit instead of spinning.
    /// Its 3 m wheelbase equals the authors' `L = 3 m`.
    pub fn race_car() -> Self {
        Self {
            model: ModelKind::Dynamic,
            mass_kg: 800.0,
            yaw_inertia_kgm2: 1100.0,
            lf_m: 1.6,
            lr_m: 1.4,
            c_r: 1.0,
            front_tire: Pacejka {
                b: 11.0,
                c: 1.9,
                d: 1.0,
                e: 0.97,
            },
            rear_tire: Pacejka {
                b: 13.0,
                c: 1.9,
                d: 1.1,
                e: 0.97,
            },
            mu: 1.6,
            steering_max_rad: 0.4,
            steering_rate_max_radps: 3.0,
            k_delta_per_s: 30.0,
            accel_max_mps2: 10.0,
            brake_max_mps2: 15.0,
            // 0.5 * 1.2 * 1.0 * 1.5 / 800: 6.3 m/s^2 of drag at 75 m/s.
            drag_per_m: 1.1e-3,
            rolling_resistance_mps2: 0.15,
            blend_speed_low_mps: 1.0,
            blend_speed_high_mps: 3.0,
        }
    }

    /// Exactly the paper's Eq. (1): `L = 3 m` (authors' code), `C_r = 1`, `K_delta = 30 1/s`,
    /// steering within +-40 deg (the Plan-B bound), no rate limit in effect (100 rad/s is far
    /// above the 21 rad/s a full 40 deg step asks of a 30 1/s lag), no drag. Tyre and inertia
    /// fields are unused by this model but kept valid.
    pub fn kinematic() -> Self {
        Self {
            model: ModelKind::Kinematic,
            mass_kg: 1500.0,
            yaw_inertia_kgm2: 2400.0,
            lf_m: 1.5,
            lr_m: 1.5,
            c_r: 1.0,
            front_tire: Pacejka {
                b: 10.0,
                c: 1.9,
                d: 1.0,
                e: 0.97,
            },
            rear_tire: Pacejka {
                b: 10.0,
                c: 1.9,
                d: 1.0,
                e: 0.97,
            },
            mu: 1.0,
            steering_max_rad: 40f64.to_radians(),
            steering_rate_max_radps: 100.0,
            k_delta_per_s: 30.0,
            accel_max_mps2: 10.0,
            brake_max_mps2: 10.0,
            drag_per_m: 0.0,
            rolling_resistance_mps2: 0.0,
            blend_speed_low_mps: 1.0,
            blend_speed_high_mps: 3.0,
        }
    }

    /// A preset by name ([`PRESET_NAMES`]).
    pub fn preset(name: &str) -> Result<Self, VehicleError> {
        match name {
            "prius" => Ok(Self::prius()),
            "race_car" => Ok(Self::race_car()),
            "kinematic" => Ok(Self::kinematic()),
            _ => Err(VehicleError {
                field: "preset".into(),
                reason: format!(
                    "unknown preset {name:?} (known: {})",
                    PRESET_NAMES.join(", ")
                ),
            }),
        }
    }

    pub fn wheelbase_m(&self) -> f64 {
        self.lf_m + self.lr_m
    }

    /// The paper's Eq. (1) parameters for this vehicle: `L` = wheelbase, this `C_r` and
    /// `K_delta`. For the dynamic presets this is the guard's (deliberately simpler) model.
    /// (Named `kinematic_params` because `VehicleParams::kinematic()` is the preset.)
    pub fn kinematic_params(&self) -> KinematicParams {
        KinematicParams {
            wheelbase_m: self.wheelbase_m(),
            c_r: self.c_r,
            k_delta_per_s: self.k_delta_per_s,
        }
    }

    /// Static axle loads `(front, rear)`, N.
    pub fn static_axle_loads_n(&self) -> (f64, f64) {
        let w = self.mass_kg * GRAVITY_MPS2;
        let l = self.wheelbase_m();
        (w * self.lr_m / l, w * self.lf_m / l)
    }

    /// Axle cornering stiffnesses `(C_f, C_r) = mu F_zi (B C D)_i` at the static loads, N/rad.
    pub fn cornering_stiffnesses_n_per_rad(&self) -> (f64, f64) {
        let (fzf, fzr) = self.static_axle_loads_n();
        (
            self.mu * fzf * self.front_tire.normalised_cornering_stiffness_per_rad(),
            self.mu * fzr * self.rear_tire.normalised_cornering_stiffness_per_rad(),
        )
    }

    /// Time constant of the lateral-velocity (body slip) response of the linear single-track
    /// model at `speed_mps`, `m v / (C_f + C_r)`, s: how long the tyres take to build the side
    /// force a steering change asks for. It grows with speed; a controller tuned for a quick
    /// car meets a slower response on a car with softer tyres per unit mass. The kinematic
    /// model responds at once: 0.
    pub fn lateral_response_time_s(&self, speed_mps: f64) -> f64 {
        if self.model == ModelKind::Kinematic {
            return 0.0;
        }
        let (cf, cr) = self.cornering_stiffnesses_n_per_rad();
        self.mass_kg * speed_mps.abs() / (cf + cr)
    }

    /// Steady-state lateral acceleration the tyres can hold, `mu g min(D_f, D_r)`, m/s^2.
    pub fn max_lateral_accel_mps2(&self) -> f64 {
        self.mu * GRAVITY_MPS2 * self.front_tire.d.min(self.rear_tire.d)
    }

    /// Tyre slip angles `(alpha_f, alpha_r)` of a steady turn at lateral acceleration
    /// `lateral_accel_mps2` (its magnitude), in the dynamic single-track model of
    /// [`crate::dynamics`] without longitudinal force.
    ///
    /// In a steady turn the yaw moment balances, `l_f F_yf cos(delta) = l_r F_yr`, and the two
    /// forces carry the car round, `F_yf cos(delta) + F_yr = m a_y`; so
    /// `F_yf cos(delta) = m a_y l_r / L = F_zf a_y / g` and `F_yr = F_zr a_y / g` (static loads
    /// `F_zf = m g l_r / L`, `F_zr = m g l_f / L`): both axles use the same share of their
    /// friction, `Pacejka_i(alpha_i) = a_y / (mu g)` (with `cos(delta) ~ 1`). Above
    /// [`Self::max_lateral_accel_mps2`] one axle is at its peak and the turn has no steady
    /// state: the slip angles at the limit are returned. The kinematic model has no tyres: 0.
    pub fn steady_state_slip_angles_rad(&self, lateral_accel_mps2: f64) -> (f64, f64) {
        if self.model == ModelKind::Kinematic {
            return (0.0, 0.0);
        }
        let a = lateral_accel_mps2.abs().min(self.max_lateral_accel_mps2());
        let share = a / (self.mu * GRAVITY_MPS2);
        (
            self.front_tire.slip_for_normalised_force_rad(share),
            self.rear_tire.slip_for_normalised_force_rad(share),
        )
    }

    /// Understeer angle `U(a_y) = alpha_f - alpha_r` of a steady turn at `lateral_accel_mps2`
    /// (magnitude): how much more steering than the kinematic angle the turn needs. Its slope at
    /// 0 is the understeer gradient `K_us = (1 / (mu g)) (1 / (B C D)_f - 1 / (B C D)_r)`
    /// (Rajamani eq. 3.15 with the cornering stiffnesses `mu F_zi (B C D)_i`); near the
    /// friction limit it grows faster than `K_us a_y`, because the front tyre's force flattens
    /// towards its peak. Positive for an understeering car.
    pub fn understeer_angle_rad(&self, lateral_accel_mps2: f64) -> f64 {
        let (af, ar) = self.steady_state_slip_angles_rad(lateral_accel_mps2);
        af - ar
    }

    /// The understeer angle at the friction limit, `U(mu g min(D_f, D_r))`: for an
    /// understeering car the front tyre at its peak slip. The steering that turns the car
    /// hardest in steady state at speed `v` is about `L mu g min(D) / v^2 + U_lim`; more only
    /// scrubs the front tyres (or, for a car whose rear saturates first, spins it).
    pub fn limit_understeer_angle_rad(&self) -> f64 {
        self.understeer_angle_rad(self.max_lateral_accel_mps2())
    }

    /// Road-wheel steering of a steady turn at `lateral_accel_mps2` (magnitude) and forward
    /// speed `speed_mps`: `delta = alpha_f + atan(L a_y / v^2 - tan(alpha_r))` (from
    /// `alpha_f = delta - atan((v_y + l_f r) / v)`, `alpha_r = -atan((v_y - l_r r) / v)` and
    /// `r = a_y / v`); about `L a_y / v^2 + U(a_y)`. The kinematic model (no tyres, no
    /// friction limit): Eq. (1)'s `atan(L a_y / (C_r v^2))`.
    pub fn steady_state_steering_rad(&self, speed_mps: f64, lateral_accel_mps2: f64) -> f64 {
        let v2 = (speed_mps * speed_mps).max(1e-9);
        if self.model == ModelKind::Kinematic {
            return (self.wheelbase_m() * lateral_accel_mps2.abs() / (self.c_r * v2)).atan();
        }
        let a = lateral_accel_mps2.abs().min(self.max_lateral_accel_mps2());
        let (af, ar) = self.steady_state_slip_angles_rad(a);
        af + (self.wheelbase_m() * a / v2 - ar.tan()).atan()
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), VehicleError> {
        // Every value in its documented range (crate::ranges::VEHICLE).
        let values = [
            ("mass_kg", self.mass_kg),
            ("yaw_inertia_kgm2", self.yaw_inertia_kgm2),
            ("lf_m", self.lf_m),
            ("lr_m", self.lr_m),
            ("c_r", self.c_r),
            ("front_tire.b", self.front_tire.b),
            ("front_tire.c", self.front_tire.c),
            ("front_tire.d", self.front_tire.d),
            ("front_tire.e", self.front_tire.e),
            ("rear_tire.b", self.rear_tire.b),
            ("rear_tire.c", self.rear_tire.c),
            ("rear_tire.d", self.rear_tire.d),
            ("rear_tire.e", self.rear_tire.e),
            ("mu", self.mu),
            ("steering_max_rad", self.steering_max_rad),
            ("steering_rate_max_radps", self.steering_rate_max_radps),
            ("k_delta_per_s", self.k_delta_per_s),
            ("accel_max_mps2", self.accel_max_mps2),
            ("brake_max_mps2", self.brake_max_mps2),
            ("drag_per_m", self.drag_per_m),
            ("rolling_resistance_mps2", self.rolling_resistance_mps2),
            ("blend_speed_low_mps", self.blend_speed_low_mps),
            ("blend_speed_high_mps", self.blend_speed_high_mps),
        ];
        crate::ranges::check_all(crate::ranges::VEHICLE, &values).map_err(|e| VehicleError {
            field: e.key.into(),
            reason: e.requirement(),
        })?;
        if !(self.blend_speed_high_mps.is_finite()
            && self.blend_speed_high_mps > self.blend_speed_low_mps)
        {
            return Err(VehicleError {
                field: "blend_speed_high_mps".into(),
                reason: format!(
                    "must be finite and above blend_speed_low_mps ({}), got {}",
                    self.blend_speed_low_mps, self.blend_speed_high_mps
                ),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lateral_response_time_closed_form() {
        // m v / (C_f + C_r) with C_i = mu F_zi B_i C_i D_i: the race car at 75 m/s.
        let p = VehicleParams::race_car();
        let (fzf, fzr) = p.static_axle_loads_n();
        let c = p.mu * (fzf * 11.0 * 1.9 * 1.0 + fzr * 13.0 * 1.9 * 1.1);
        assert!((p.lateral_response_time_s(75.0) - 800.0 * 75.0 / c).abs() < 1e-12);
        assert!((0.19..0.21).contains(&p.lateral_response_time_s(75.0)));
        // Softer tyres per unit mass: the Prius responds about 1.6 times slower.
        let prius = VehicleParams::prius().lateral_response_time_s(75.0);
        assert!(prius > 1.5 * p.lateral_response_time_s(75.0), "{prius}");
        assert_eq!(
            VehicleParams::kinematic().lateral_response_time_s(75.0),
            0.0
        );
    }

    #[test]
    fn presets_are_valid() {
        for name in PRESET_NAMES {
            VehicleParams::preset(name).unwrap().validate().unwrap();
        }
        assert!(VehicleParams::preset("tractor").is_err());
    }

    #[test]
    fn dynamic_presets_understeer() {
        // Understeer gradient (m / L) (lr / C_f - lf / C_r) > 0 keeps the car stable at speed.
        for p in [VehicleParams::prius(), VehicleParams::race_car()] {
            let (fz_f, fz_r) = p.static_axle_loads_n();
            let c_f = p.mu * fz_f * p.front_tire.normalised_cornering_stiffness_per_rad();
            let c_r = p.mu * fz_r * p.rear_tire.normalised_cornering_stiffness_per_rad();
            assert!(p.lr_m / c_f - p.lf_m / c_r > 0.0);
        }
    }

    #[test]
    fn pacejka_peak_is_d() {
        let t = VehicleParams::prius().front_tire;
        let a = t.peak_slip_rad();
        assert!(
            (t.normalised_force(a) - t.d).abs() < 1e-6,
            "{}",
            t.normalised_force(a)
        );
        assert!(a > 0.05 && a < 0.5, "{a}");
    }

    #[test]
    fn slip_for_force_inverts_the_rising_branch() {
        for t in [
            VehicleParams::race_car().front_tire,
            VehicleParams::prius().rear_tire,
        ] {
            for f in [0.05, 0.3, 0.7, 0.95, 0.999] {
                let f = f * t.d;
                let a = t.slip_for_normalised_force_rad(f);
                assert!((t.normalised_force(a) - f).abs() < 1e-9, "{f}: {a}");
                assert!(a < t.peak_slip_rad());
            }
            assert_eq!(t.slip_for_normalised_force_rad(0.0), 0.0);
            assert_eq!(t.slip_for_normalised_force_rad(2.0), t.peak_slip_rad());
        }
    }

    #[test]
    fn understeer_angle_has_the_linear_gradient_and_the_front_peak_at_the_limit() {
        for p in [VehicleParams::prius(), VehicleParams::race_car()] {
            let mu_g = p.mu * GRAVITY_MPS2;
            let k_us = (1.0 / p.front_tire.normalised_cornering_stiffness_per_rad()
                - 1.0 / p.rear_tire.normalised_cornering_stiffness_per_rad())
                / mu_g;
            // The same gradient as m / L (l_r / C_f - l_f / C_r) with C_i = mu F_zi (B C D)_i.
            let (fz_f, fz_r) = p.static_axle_loads_n();
            let c_f = p.mu * fz_f * p.front_tire.normalised_cornering_stiffness_per_rad();
            let c_r = p.mu * fz_r * p.rear_tire.normalised_cornering_stiffness_per_rad();
            let k_rajamani = p.mass_kg / p.wheelbase_m() * (p.lr_m / c_f - p.lf_m / c_r);
            assert!((k_us - k_rajamani).abs() < 1e-12 * k_us.abs().max(1.0));
            let a = 1e-3 * mu_g;
            let slope = p.understeer_angle_rad(a) / a;
            assert!((slope - k_us).abs() < 1e-3 * k_us, "{slope} vs {k_us}");
            // At the limit the front (lower D) is at its peak, and the angle is well above
            // the linear extrapolation.
            let lim = p.max_lateral_accel_mps2();
            let (af, ar) = p.steady_state_slip_angles_rad(lim);
            assert!((af - p.front_tire.peak_slip_rad()).abs() < 1e-9);
            assert!(ar < p.rear_tire.peak_slip_rad());
            assert!(p.limit_understeer_angle_rad() > 3.0 * k_us * lim);
            // Steering: kinematic plus understeer, about.
            let d = p.steady_state_steering_rad(40.0, 0.5 * lim);
            let approx = p.wheelbase_m() * 0.5 * lim / 1600.0 + p.understeer_angle_rad(0.5 * lim);
            assert!((d - approx).abs() < 1e-3, "{d} vs {approx}");
        }
        let k = VehicleParams::kinematic();
        assert_eq!(k.limit_understeer_angle_rad(), 0.0);
        let d = k.steady_state_steering_rad(20.0, 4.0);
        assert!((20.0f64.powi(2) * d.tan() / k.wheelbase_m() - 4.0).abs() < 1e-12);
    }

    #[test]
    fn validation_names_the_field() {
        let mut p = VehicleParams::prius();
        p.mu = -1.0;
        assert_eq!(p.validate().unwrap_err().field, "mu");
        let mut p = VehicleParams::prius();
        p.blend_speed_high_mps = 0.5;
        assert_eq!(p.validate().unwrap_err().field, "blend_speed_high_mps");
    }
}
