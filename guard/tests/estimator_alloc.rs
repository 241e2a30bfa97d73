//! Estimator updates never allocate and their memory does not grow with history: a counting
//! global allocator (this test binary only) watches 60 000 updates of every estimator on
//! evaluation-family traces of every load class (the conformal mixture's tail windows rebuild
//! after load drops: that path is exercised too).

use guard::estimators::from_spec;

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{allocations, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn no_estimator_allocates_per_update() {
    // Traces first (they allocate), then the estimators, then count only the updates.
    let traces: Vec<Vec<f64>> = plant::compute_delay::family(6, 1)
        .iter()
        .map(|m| m.generate().unwrap())
        .collect();
    for spec in [
        "influence",
        "calibrated:0.01",
        "conformal:0.01",
        "conformal:0.05",
        "aci_quantile:0.01",
        "window_max:30",
        "ewma:3",
        "rfc6298",
        "p2:0.99",
    ] {
        let mut e = from_spec(spec).unwrap();
        let before = allocations();
        let mut n = 0;
        for t in &traces {
            for &x in t.iter().cycle().take(10_000) {
                e.observe(x).unwrap();
                std::hint::black_box(e.bound_s());
                n += 1;
            }
        }
        let allocs = allocations() - before;
        assert_eq!(allocs, 0, "{spec}: {allocs} allocations in {n} updates");
    }
}
