//! The weights file: small JSON text with the net, the policy configuration it must run with,
//! and the training configuration and losses it came from.
//!
//! ```json
//! {
//!   "format": "delayguard-mlp-v1",
//!   "name": "mlp",
//!   "architecture": "3-4-16-4-1 tanh, output x steering_limit_rad",
//!   "input_scale": [sx, sy, stheta],
//!   "layers": [ {"weights": [[..3 values..] x4], "bias": [..4..]},
//!               {"weights": [[..4..] x16], "bias": [..16..]},
//!               {"weights": [[..16..] x4], "bias": [..4..]},
//!               {"weights": [[..4..] x1], "bias": [..1..]} ],
//!   "policy": { PolicyConfig },
//!   "training": { TrainConfig } or null,
//!   "result": { TrainSummary } or null
//! }
//! ```
//!
//! Numbers are written in the shortest form that reads back to the same `f64`, so saving and
//! loading is exact. Loading checks every shape and value and names the offending field.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::mlp::{Mlp, HIDDEN_1, HIDDEN_2, HIDDEN_3, INPUTS, PARAMETER_COUNT};
use crate::policy::{PolicyConfig, PolicyError};
use crate::train::{TrainConfig, TrainSummary};

pub const FORMAT: &str = "delayguard-mlp-v1";
const ARCHITECTURE: &str = "3-4-16-4-1 tanh, output x steering_limit_rad";

/// Names accepted by [`builtin_file`] and `DrivingPolicy::builtin`.
pub const BUILTIN_NAMES: &[&str] = &["mlp", "mlp_smooth"];

const BUILTINS: &[(&str, &str)] = &[
    ("mlp", include_str!("../weights/mlp.json")),
    ("mlp_smooth", include_str!("../weights/mlp_smooth.json")),
];

/// A weights file in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct WeightsFile {
    pub name: String,
    pub mlp: Mlp,
    /// The configuration the net was trained with (its features depend on the look-ahead).
    pub policy: PolicyConfig,
    pub training: Option<TrainConfig>,
    pub result: Option<TrainSummary>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    format: String,
    name: String,
    architecture: String,
    input_scale: Vec<f64>,
    layers: Vec<RawLayer>,
    policy: PolicyConfig,
    training: Option<TrainConfig>,
    result: Option<TrainSummary>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLayer {
    weights: Vec<Vec<f64>>,
    bias: Vec<f64>,
}

/// `(rows, cols)` of each layer's weight matrix.
const SHAPES: [(usize, usize); 4] = [
    (HIDDEN_1, INPUTS),
    (HIDDEN_2, HIDDEN_1),
    (HIDDEN_3, HIDDEN_2),
    (1, HIDDEN_3),
];

/// The committed weights file `name` (see [`BUILTIN_NAMES`]).
pub fn builtin_file(name: &str) -> Result<WeightsFile, PolicyError> {
    let text = BUILTINS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .ok_or_else(|| PolicyError::UnknownBuiltin {
            name: name.to_string(),
            known: BUILTIN_NAMES.join(", "),
        })?;
    WeightsFile::from_json_str(text, &format!("builtin {name}"))
}

impl WeightsFile {
    pub fn load(path: &Path) -> Result<Self, PolicyError> {
        let text = std::fs::read_to_string(path).map_err(|source| PolicyError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json_str(&text, &path.display().to_string())
    }

    /// Parses and checks; `origin` names the source in errors (a path, "builtin mlp").
    pub fn from_json_str(text: &str, origin: &str) -> Result<Self, PolicyError> {
        let raw: Raw = serde_json::from_str(text).map_err(|source| PolicyError::Parse {
            origin: origin.to_string(),
            source,
        })?;
        let err = |field: String, message: String| PolicyError::Format {
            origin: origin.to_string(),
            field,
            message,
        };
        if raw.format != FORMAT {
            return Err(err(
                "format".into(),
                format!("{:?} is not {FORMAT:?}", raw.format),
            ));
        }
        if raw.input_scale.len() != INPUTS {
            return Err(err(
                "input_scale".into(),
                format!("expected {INPUTS} values, found {}", raw.input_scale.len()),
            ));
        }
        if let Some(i) = raw.input_scale.iter().position(|v| !v.is_finite()) {
            return Err(err(
                format!("input_scale[{i}]"),
                "not a finite number".into(),
            ));
        }
        if raw.layers.len() != SHAPES.len() {
            return Err(err(
                "layers".into(),
                format!(
                    "expected {} layers, found {}",
                    SHAPES.len(),
                    raw.layers.len()
                ),
            ));
        }
        let mut params = [0.0; PARAMETER_COUNT];
        let mut k = 0;
        for (l, (layer, &(rows, cols))) in raw.layers.iter().zip(SHAPES.iter()).enumerate() {
            if layer.weights.len() != rows {
                return Err(err(
                    format!("layers[{l}].weights"),
                    format!("expected {rows} rows, found {}", layer.weights.len()),
                ));
            }
            for (r, row) in layer.weights.iter().enumerate() {
                if row.len() != cols {
                    return Err(err(
                        format!("layers[{l}].weights[{r}]"),
                        format!("expected {cols} values, found {}", row.len()),
                    ));
                }
                for (c, &v) in row.iter().enumerate() {
                    if !v.is_finite() {
                        return Err(err(
                            format!("layers[{l}].weights[{r}][{c}]"),
                            "not a finite number".into(),
                        ));
                    }
                    params[k] = v;
                    k += 1;
                }
            }
            if layer.bias.len() != rows {
                return Err(err(
                    format!("layers[{l}].bias"),
                    format!("expected {rows} values, found {}", layer.bias.len()),
                ));
            }
            for (r, &v) in layer.bias.iter().enumerate() {
                if !v.is_finite() {
                    return Err(err(
                        format!("layers[{l}].bias[{r}]"),
                        "not a finite number".into(),
                    ));
                }
                params[k] = v;
                k += 1;
            }
        }
        raw.policy.validate().map_err(|e| match e {
            PolicyError::Config { field, message } => err(format!("policy.{field}"), message),
            other => other,
        })?;
        let input_scale = [raw.input_scale[0], raw.input_scale[1], raw.input_scale[2]];
        Ok(Self {
            name: raw.name,
            mlp: Mlp::from_parameters(input_scale, &params),
            policy: raw.policy,
            training: raw.training,
            result: raw.result,
        })
    }

    pub fn to_json_string(&self) -> String {
        let p = self.mlp.parameters();
        let mut k = 0;
        let layers = SHAPES
            .iter()
            .map(|&(rows, cols)| {
                let weights = (0..rows)
                    .map(|_| {
                        let row = p[k..k + cols].to_vec();
                        k += cols;
                        row
                    })
                    .collect();
                let bias = p[k..k + rows].to_vec();
                k += rows;
                RawLayer { weights, bias }
            })
            .collect();
        let raw = Raw {
            format: FORMAT.to_string(),
            name: self.name.clone(),
            architecture: ARCHITECTURE.to_string(),
            input_scale: self.mlp.input_scale().to_vec(),
            layers,
            policy: self.policy.clone(),
            training: self.training.clone(),
            result: self.result.clone(),
        };
        // Serialising plain data with finite floats cannot fail.
        let mut s = serde_json::to_string_pretty(&raw).unwrap_or_default();
        s.push('\n');
        s
    }

    pub fn save(&self, path: &Path) -> Result<(), PolicyError> {
        std::fs::write(path, self.to_json_string()).map_err(|source| PolicyError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}
