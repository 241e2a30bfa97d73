//! delayguard: the delay-aware safety sidecar (paper: Kalaria, Lin, Dolan).
//!
//! See `docs/architecture.md` for the module map.
