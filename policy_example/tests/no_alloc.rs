//! Inference allocates nothing: a counting global allocator sees zero allocations in
//! `DrivingPolicy::act` (features, MLP forward pass and speed controller).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use ipc_schema::VehicleState;
use plant::track::Track;
use policy_example::{DrivingPolicy, PolicyConfig};

struct Counting;

thread_local! {
    // Per thread, so the test harness's other threads do not count.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|c| c.get())
}

#[test]
fn act_does_not_allocate() {
    let track = Track::builtin("berlin_2018").unwrap();
    let policy =
        DrivingPolicy::builtin("mlp", track, PolicyConfig::builtin("mlp").unwrap()).unwrap();
    let states: Vec<VehicleState> = (0..500)
        .map(|i| {
            let (x, y, th) = policy.track().point_at(i as f64 * 4.7);
            VehicleState {
                x_m: x + (i % 7) as f64 * 0.3,
                y_m: y - (i % 5) as f64 * 0.2,
                yaw_rad: th + 0.01 * (i % 11) as f64,
                speed_mps: (i % 80) as f64,
                ..Default::default()
            }
        })
        .collect();
    // Including states far off the track (the projection's slow path).
    let far = VehicleState {
        x_m: 1e4,
        y_m: -1e4,
        speed_mps: 10.0,
        ..Default::default()
    };
    let before = allocations();
    let mut sum = 0.0;
    for s in states.iter().chain(std::iter::once(&far)) {
        let a = policy.act(s);
        sum += a.steering_rad + a.accel_mps2;
    }
    let after = allocations();
    assert!(sum.is_finite());
    assert_eq!(after - before, 0, "act allocated {} times", after - before);
    // The counter works: a Vec allocates.
    let v: Vec<u8> = Vec::with_capacity(16);
    assert!(allocations() > after);
    drop(v);
}
