//! Vehicle parameters and presets.
//!
//! A [`VehicleParams`] describes either the dynamic single-track model of
//! [`crate::dynamics`] (Pacejka tyres, friction, low-speed blend to a kinematic model) or,
//! with [`ModelKind::Kinematic`], exactly the paper's Eq. (1) (see [`crate::kinematic`]).
//! Every preset derives the guard's prediction model with [`VehicleParams::kinematic`].

use serde::{Deserialize, Serialize};

use crate::kinematic::KinematicParams;

/// Standard gravity, m/s^2.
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

    /// Steady-state lateral acceleration the tyres can hold, `mu g min(D_f, D_r)`, m/s^2.
    pub fn max_lateral_accel_mps2(&self) -> f64 {
        self.mu * GRAVITY_MPS2 * self.front_tire.d.min(self.rear_tire.d)
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), VehicleError> {
        let positive = [
            ("mass_kg", self.mass_kg),
            ("yaw_inertia_kgm2", self.yaw_inertia_kgm2),
            ("lf_m", self.lf_m),
            ("lr_m", self.lr_m),
            ("c_r", self.c_r),
            ("mu", self.mu),
            ("steering_max_rad", self.steering_max_rad),
            ("steering_rate_max_radps", self.steering_rate_max_radps),
            ("k_delta_per_s", self.k_delta_per_s),
            ("accel_max_mps2", self.accel_max_mps2),
            ("brake_max_mps2", self.brake_max_mps2),
            ("front_tire.b", self.front_tire.b),
            ("front_tire.c", self.front_tire.c),
            ("front_tire.d", self.front_tire.d),
            ("rear_tire.b", self.rear_tire.b),
            ("rear_tire.c", self.rear_tire.c),
            ("rear_tire.d", self.rear_tire.d),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(VehicleError {
                    field: field.into(),
                    reason: format!("must be a positive finite number, got {v}"),
                });
            }
        }
        let non_negative = [
            ("drag_per_m", self.drag_per_m),
            ("rolling_resistance_mps2", self.rolling_resistance_mps2),
            ("blend_speed_low_mps", self.blend_speed_low_mps),
        ];
        for (field, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(VehicleError {
                    field: field.into(),
                    reason: format!("must be a non-negative finite number, got {v}"),
                });
            }
        }
        for (field, e) in [
            ("front_tire.e", self.front_tire.e),
            ("rear_tire.e", self.rear_tire.e),
        ] {
            // E > 1 makes the force curve fold back; the magic formula is meant for E <= 1.
            if !(e.is_finite() && e <= 1.0) {
                return Err(VehicleError {
                    field: field.into(),
                    reason: format!("must be finite and at most 1, got {e}"),
                });
            }
        }
        if self.steering_max_rad >= std::f64::consts::FRAC_PI_2 {
            return Err(VehicleError {
                field: "steering_max_rad".into(),
                reason: format!(
                    "must be below pi/2 (tan is unbounded there), got {}",
                    self.steering_max_rad
                ),
            });
        }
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
    fn validation_names_the_field() {
        let mut p = VehicleParams::prius();
        p.mu = -1.0;
        assert_eq!(p.validate().unwrap_err().field, "mu");
        let mut p = VehicleParams::prius();
        p.blend_speed_high_mps = 0.5;
        assert_eq!(p.validate().unwrap_err().field, "blend_speed_high_mps");
    }
}
