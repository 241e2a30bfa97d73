//! The robustness sweep (placeholder while the harness is brought up).
