//! The paper's learning-enabled (LE) lateral controller network (Experiment C, "Closed track
//! scenario"): a feed-forward net with hidden layers `(4, 16, 4)`, inputs
//! `[dx, dy, dtheta]`, one output, the steering angle.
//!
//! The layers are `tanh` ([`tanh`]); the output is `tanh` as well, so the net returns a steering command
//! normalised to `(-1, 1)` that the policy multiplies by its steering limit (a bounded output
//! cannot ask for more than the actuator can do, and keeps the gradient finite at the limit).
//! The inputs are multiplied by a fixed per-feature scale first (stored with the weights) so
//! that metres and radians enter the first layer with comparable magnitudes.
//!
//! Everything is `nalgebra` fixed-size (`SMatrix`/`SVector`): a forward pass lives on the
//! stack and never allocates.

use nalgebra::{SMatrix, SVector};

/// Inputs of the net: `[dx_m, dy_m, dtheta_rad]`.
pub const INPUTS: usize = 3;
pub const HIDDEN_1: usize = 4;
pub const HIDDEN_2: usize = 16;
pub const HIDDEN_3: usize = 4;
/// Number of trainable parameters (weights and biases of the four layers).
pub const PARAMETER_COUNT: usize = HIDDEN_1 * (INPUTS + 1)
    + HIDDEN_2 * (HIDDEN_1 + 1)
    + HIDDEN_3 * (HIDDEN_2 + 1)
    + (HIDDEN_3 + 1);

/// The feature vector `[dx_m, dy_m, dtheta_rad]` (see [`crate::course`]).
pub type Features = SVector<f64, INPUTS>;

/// The `(4, 16, 4)` tanh network.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    /// Multiplies the features before the first layer (fixed, not trained).
    pub(crate) input_scale: SVector<f64, INPUTS>,
    pub(crate) w1: SMatrix<f64, HIDDEN_1, INPUTS>,
    pub(crate) b1: SVector<f64, HIDDEN_1>,
    pub(crate) w2: SMatrix<f64, HIDDEN_2, HIDDEN_1>,
    pub(crate) b2: SVector<f64, HIDDEN_2>,
    pub(crate) w3: SMatrix<f64, HIDDEN_3, HIDDEN_2>,
    pub(crate) b3: SVector<f64, HIDDEN_3>,
    pub(crate) w4: SMatrix<f64, 1, HIDDEN_3>,
    pub(crate) b4: f64,
}

/// Activations of one forward pass, kept for back-propagation.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Trace {
    pub x: SVector<f64, INPUTS>,
    pub h1: SVector<f64, HIDDEN_1>,
    pub h2: SVector<f64, HIDDEN_2>,
    pub h3: SVector<f64, HIDDEN_3>,
    pub out: f64,
}

impl Mlp {
    /// All weights zero except the input scale: outputs 0 everywhere. The training starts from
    /// [`Mlp::from_parameters`] with random values instead.
    pub fn zeros(input_scale: [f64; INPUTS]) -> Self {
        Self {
            input_scale: SVector::from(input_scale),
            w1: SMatrix::zeros(),
            b1: SVector::zeros(),
            w2: SMatrix::zeros(),
            b2: SVector::zeros(),
            w3: SMatrix::zeros(),
            b3: SVector::zeros(),
            w4: SMatrix::zeros(),
            b4: 0.0,
        }
    }

    /// Normalised steering command in `(-1, 1)` for the features.
    #[inline]
    pub fn forward(&self, features: &Features) -> f64 {
        self.trace(features).out
    }

    #[inline]
    pub(crate) fn trace(&self, features: &Features) -> Trace {
        let x = features.component_mul(&self.input_scale);
        let h1 = (self.w1 * x + self.b1).map(tanh);
        let h2 = (self.w2 * h1 + self.b2).map(tanh);
        let h3 = (self.w3 * h2 + self.b3).map(tanh);
        let out = tanh((self.w4 * h3)[0] + self.b4);
        Trace { x, h1, h2, h3, out }
    }

    pub fn input_scale(&self) -> [f64; INPUTS] {
        self.input_scale.into()
    }

    /// The trainable parameters in a fixed order: for each layer, the weights row by row, then
    /// the biases.
    pub fn parameters(&self) -> [f64; PARAMETER_COUNT] {
        let mut out = [0.0; PARAMETER_COUNT];
        let mut k = 0;
        let mut push = |v: f64| {
            out[k] = v;
            k += 1;
        };
        push_layer(&self.w1, &self.b1, &mut push);
        push_layer(&self.w2, &self.b2, &mut push);
        push_layer(&self.w3, &self.b3, &mut push);
        push_layer(&self.w4, &SVector::<f64, 1>::new(self.b4), &mut push);
        out
    }

    /// Inverse of [`Mlp::parameters`].
    pub fn from_parameters(input_scale: [f64; INPUTS], p: &[f64; PARAMETER_COUNT]) -> Self {
        let mut it = p.iter().copied();
        let mut next = || it.next().unwrap_or(0.0);
        let (w1, b1) = pull_layer(&mut next);
        let (w2, b2) = pull_layer(&mut next);
        let (w3, b3) = pull_layer(&mut next);
        let (w4, b4): (SMatrix<f64, 1, HIDDEN_3>, SVector<f64, 1>) = pull_layer(&mut next);
        Self {
            input_scale: SVector::from(input_scale),
            w1,
            b1,
            w2,
            b2,
            w3,
            b3,
            w4,
            b4: b4[0],
        }
    }

    /// Gradient of `out` with respect to the parameters (same order as [`Mlp::parameters`]),
    /// scaled by `d_loss_d_out`, added into `grad`.
    pub(crate) fn accumulate_gradient(
        &self,
        t: &Trace,
        d_loss_d_out: f64,
        grad: &mut [f64; PARAMETER_COUNT],
    ) {
        // d tanh(z) / dz = 1 - tanh(z)^2.
        let d4 = d_loss_d_out * (1.0 - t.out * t.out);
        let g3 = self.w4.transpose() * d4;
        let d3 = g3.component_mul(&t.h3.map(|h| 1.0 - h * h));
        let g2 = self.w3.transpose() * d3;
        let d2 = g2.component_mul(&t.h2.map(|h| 1.0 - h * h));
        let g1 = self.w2.transpose() * d2;
        let d1 = g1.component_mul(&t.h1.map(|h| 1.0 - h * h));

        let mut k = 0;
        let mut add = |v: f64| {
            grad[k] += v;
            k += 1;
        };
        outer_into(&d1, &t.x, &mut add);
        outer_into(&d2, &t.h1, &mut add);
        outer_into(&d3, &t.h2, &mut add);
        outer_into(&SVector::<f64, 1>::new(d4), &t.h3, &mut add);
    }
}

/// `tanh(z) = 1 - 2 / (exp(2z) + 1)`: the activation, written through `exp`, which is about
/// twice as fast as the C library's `tanh` and the bulk of an inference is the 25 activations.
/// It agrees with `f64::tanh` to a few 1e-16 absolute (the cancellation near 0 costs relative
/// precision, not absolute), saturates to exactly +-1 and never returns NaN for finite input.
#[inline]
pub fn tanh(z: f64) -> f64 {
    1.0 - 2.0 / ((2.0 * z).exp() + 1.0)
}

fn push_layer<const R: usize, const C: usize>(
    w: &SMatrix<f64, R, C>,
    b: &SVector<f64, R>,
    push: &mut impl FnMut(f64),
) {
    for r in 0..R {
        for c in 0..C {
            push(w[(r, c)]);
        }
    }
    for r in 0..R {
        push(b[r]);
    }
}

fn pull_layer<const R: usize, const C: usize>(
    next: &mut impl FnMut() -> f64,
) -> (SMatrix<f64, R, C>, SVector<f64, R>) {
    let mut w = SMatrix::<f64, R, C>::zeros();
    for r in 0..R {
        for c in 0..C {
            w[(r, c)] = next();
        }
    }
    let mut b = SVector::<f64, R>::zeros();
    for r in 0..R {
        b[r] = next();
    }
    (w, b)
}

/// Layer gradient in parameter order: `delta * input^T` row by row, then `delta` (biases).
fn outer_into<const R: usize, const C: usize>(
    delta: &SVector<f64, R>,
    input: &SVector<f64, C>,
    add: &mut impl FnMut(f64),
) {
    for r in 0..R {
        for c in 0..C {
            add(delta[r] * input[c]);
        }
    }
    for r in 0..R {
        add(delta[r]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample_mlp(seed: u64) -> Mlp {
        let mut s = seed;
        let mut p = [0.0; PARAMETER_COUNT];
        for v in p.iter_mut() {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            *v = ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 1.5;
        }
        Mlp::from_parameters([0.1, 0.5, 2.0], &p)
    }

    #[test]
    fn parameter_count_matches_layout() {
        // 4x3+4, 16x4+16, 4x16+4, 1x4+1.
        assert_eq!(PARAMETER_COUNT, 16 + 80 + 68 + 5);
    }

    #[test]
    fn parameters_round_trip() {
        let m = sample_mlp(7);
        let p = m.parameters();
        assert_eq!(Mlp::from_parameters(m.input_scale(), &p), m);
    }

    #[test]
    fn activation_is_tanh() {
        for i in -4000..=4000 {
            let z = i as f64 * 0.005;
            assert!((tanh(z) - z.tanh()).abs() <= 4e-16, "{z}");
        }
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(800.0), 1.0);
        assert_eq!(tanh(-800.0), -1.0);
        assert!(tanh(f64::NAN).is_nan());
    }

    #[test]
    fn zeros_outputs_zero() {
        let m = Mlp::zeros([1.0; 3]);
        assert_eq!(m.forward(&Features::new(3.0, -1.0, 0.2)), 0.0);
    }

    proptest! {
        /// Back-propagation agrees with central finite differences.
        #[test]
        fn gradient_matches_finite_differences(
            seed in 0u64..1000,
            dx in 0.0f64..30.0, dy in -5.0f64..5.0, dth in -1.0f64..1.0,
        ) {
            let m = sample_mlp(seed);
            let f = Features::new(dx, dy, dth);
            let mut grad = [0.0; PARAMETER_COUNT];
            m.accumulate_gradient(&m.trace(&f), 1.0, &mut grad);
            let p = m.parameters();
            let h = 1e-6;
            for i in 0..PARAMETER_COUNT {
                let mut up = p;
                up[i] += h;
                let mut dn = p;
                dn[i] -= h;
                let fd = (Mlp::from_parameters(m.input_scale(), &up).forward(&f)
                    - Mlp::from_parameters(m.input_scale(), &dn).forward(&f))
                    / (2.0 * h);
                prop_assert!((fd - grad[i]).abs() < 1e-7, "param {} fd {} bp {}", i, fd, grad[i]);
            }
        }

        #[test]
        fn output_is_bounded(seed in 0u64..1000, dx in -1e3f64..1e3, dy in -1e3f64..1e3, dth in -4.0f64..4.0) {
            let out = sample_mlp(seed).forward(&Features::new(dx, dy, dth));
            prop_assert!(out.abs() <= 1.0);
        }
    }
}
