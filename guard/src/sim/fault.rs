//! Faults injected into a simulated run (`guard sim --fault KIND@T_S`, issue 9): what the guard's
//! own failure paths do, deterministically, on the simulated clock.
//!
//! | kind | from `T` on (plant time) |
//! | --- | --- |
//! | `crash` | the policy is dead: every query fails at once (`PolicyFault::Dead`); unguarded, no more commands reach the plant (it holds the last one) |
//! | `hang` | the policy never answers: every guard cycle waits its `cycle_deadline_s` and times out; unguarded, no more commands |
//! | `nan` | the policy answers NaN (the guard refuses it; unguarded, the harness sends no non-finite command) |
//! | `state-jump` | one measured state (the first cycle at or after `T`) is displaced by [`STATE_JUMP_M`] sideways |
//! | `plant-restart` | the plant's timebase and sequence numbers start again at 0 (the car itself goes on): the guard's clock follows the new epoch as the live plant clock does, and its buffer is rebased ([`crate::core::GuardCore::rebase_time`]) |
//!
//! The policy faults last to the end of the run (a process that died stays dead); the state
//! faults are one-off events after which the guard may recover.

use std::fmt;
use std::str::FromStr;

use serde::{Serialize, Serializer};

/// Sideways displacement of a `state-jump`, m.
pub const STATE_JUMP_M: f64 = 100.0;

/// What goes wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum FaultKind {
    Crash,
    Hang,
    Nan,
    StateJump,
    PlantRestart,
}

impl FaultKind {
    pub const ALL: [FaultKind; 5] = [
        FaultKind::Crash,
        FaultKind::Hang,
        FaultKind::Nan,
        FaultKind::StateJump,
        FaultKind::PlantRestart,
    ];

    pub fn name(self) -> &'static str {
        match self {
            FaultKind::Crash => "crash",
            FaultKind::Hang => "hang",
            FaultKind::Nan => "nan",
            FaultKind::StateJump => "state-jump",
            FaultKind::PlantRestart => "plant-restart",
        }
    }

    /// Whether it is the policy that fails (from `T` to the end of the run).
    pub fn is_policy_fault(self) -> bool {
        matches!(self, FaultKind::Crash | FaultKind::Hang | FaultKind::Nan)
    }
}

/// One injected fault: `KIND@T_S`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InjectedFault {
    pub kind: FaultKind,
    /// Plant time it happens, s.
    pub at_s: f64,
}

impl InjectedFault {
    pub fn at_ns(&self) -> u64 {
        crate::clock::secs_to_ns(self.at_s)
    }
}

impl fmt::Display for InjectedFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}@{}", self.kind.name(), self.at_s)
    }
}

impl Serialize for InjectedFault {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// A `--fault` that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--fault {given:?}: {why} (use KIND@T_S, KIND one of crash, hang, nan, state-jump, plant-restart; T_S the plant time in seconds, in [0, 1e6])")]
pub struct FaultParseError {
    pub given: String,
    pub why: &'static str,
}

impl FromStr for InjectedFault {
    type Err = FaultParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = |why| FaultParseError {
            given: s.to_string(),
            why,
        };
        let (kind, at) = s.trim().split_once('@').ok_or_else(|| err("no @"))?;
        let kind = FaultKind::ALL
            .into_iter()
            .find(|k| k.name() == kind.trim())
            .ok_or_else(|| err("unknown kind"))?;
        let at_s: f64 = at.trim().parse().map_err(|_| err("time is not a number"))?;
        if !(0.0..=1e6).contains(&at_s) {
            return Err(err("time out of range"));
        }
        Ok(InjectedFault { kind, at_s })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_parse_and_print_back() {
        for k in FaultKind::ALL {
            let f: InjectedFault = format!("{}@12.5", k.name()).parse().unwrap();
            assert_eq!(f.kind, k);
            assert_eq!(f.at_s, 12.5);
            assert_eq!(f.to_string().parse::<InjectedFault>().unwrap(), f);
        }
        for bad in [
            "crash",
            "boom@1",
            "crash@x",
            "crash@-1",
            "crash@inf",
            "crash@NaN",
        ] {
            let e = bad.parse::<InjectedFault>().unwrap_err();
            assert!(e.to_string().contains(bad), "{e}");
        }
    }
}
