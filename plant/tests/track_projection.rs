//! Track geometry: projection on a circle of known radius, arc length, curvature, bounds,
//! and the bundled tracks (issue part 5).

use std::f64::consts::PI;

use plant::track::{wrap_angle_rad, Track, TrackPoint};

const R: f64 = 40.0;
const N: usize = 3600;

fn circle() -> Track {
    Track::circle(R, N, 5.0).unwrap()
}

/// Largest gap between the polygon and the true circle.
fn sagitta() -> f64 {
    R * (1.0 - (PI / N as f64).cos())
}

#[test]
fn circle_length_and_curvature() {
    let t = circle();
    // Perimeter of the inscribed regular N-gon.
    let perimeter = 2.0 * N as f64 * R * (PI / N as f64).sin();
    assert!((t.length_m() - perimeter).abs() < 1e-9);
    assert!((t.total_turn_rad() - 2.0 * PI).abs() < 1e-9);
    for i in 0..100 {
        let s = i as f64 * t.length_m() / 100.0;
        assert!(
            (t.curvature_at(s) - 1.0 / R).abs() < 1e-6,
            "{}",
            t.curvature_at(s)
        );
    }
}

#[test]
fn circle_projection_gives_angle_radius_and_heading() {
    let t = circle();
    let len = t.length_m();
    for i in 0..360 {
        let angle = i as f64 * PI / 180.0 + 0.0123;
        for &radius in &[R - 4.0, R - 0.5, R, R + 0.7, R + 3.9, R + 30.0] {
            let (x, y) = (radius * angle.cos(), radius * angle.sin());
            let yaw = angle + PI / 2.0 + 0.2;
            let p = t.project(x, y, yaw);
            // Counter-clockwise: arc length grows with the angle, left is inwards. Off the
            // circle the foot point on a chord is not proportional to the angle; the gap is
            // less than one chord.
            let s_expected = angle / (2.0 * PI) * len;
            let chord = len / N as f64;
            assert!(
                t.signed_s_difference_m(s_expected, p.s_m).abs() < chord,
                "{p:?} vs s {s_expected}"
            );
            assert!(
                (p.lateral_error_m - (R - radius)).abs() < sagitta() + 1e-9,
                "{p:?}"
            );
            assert!(
                (p.heading_error_rad - 0.2).abs() < 2.0 * PI / N as f64,
                "{p:?}"
            );
            let inside = (radius - R).abs() <= 5.0 - sagitta();
            if inside || (radius - R).abs() > 5.0 + sagitta() {
                assert_eq!(t.is_inside(&p), inside, "radius {radius}");
            }
        }
    }
}

#[test]
fn point_at_wraps_and_interpolates() {
    let t = circle();
    let len = t.length_m();
    for i in 0..50 {
        let s = i as f64 * 7.3;
        let (x, y, h) = t.point_at(s);
        let (x2, y2, h2) = t.point_at(s + 3.0 * len);
        assert!((x - x2).abs() < 1e-9 && (y - y2).abs() < 1e-9);
        assert!(wrap_angle_rad(h - h2).abs() < 1e-9);
        let (x3, y3, _) = t.point_at(s - len);
        assert!((x - x3).abs() < 1e-9 && (y - y3).abs() < 1e-9);
        // On the circle, heading is tangent (angle + pi/2).
        assert!((x.hypot(y) - R).abs() <= sagitta() + 1e-12);
        assert!(wrap_angle_rad(h - (y.atan2(x) + PI / 2.0)).abs() < 2.0 * PI / N as f64);
        // The projection of the point itself is itself.
        let p = t.project(x, y, h);
        assert!(t.signed_s_difference_m(s, p.s_m).abs() < 1e-6, "{s} {p:?}");
        assert!(p.lateral_error_m.abs() < 1e-9);
    }
}

#[test]
fn clockwise_track_has_negative_curvature_and_left_is_outwards() {
    let pts: Vec<TrackPoint> = (0..720)
        .map(|i| {
            let a = -2.0 * PI * i as f64 / 720.0;
            TrackPoint {
                x_m: R * a.cos(),
                y_m: R * a.sin(),
                w_right_m: 2.0,
                w_left_m: 6.0,
            }
        })
        .collect();
    let t = Track::from_points(&pts).unwrap();
    assert!((t.total_turn_rad() + 2.0 * PI).abs() < 1e-9);
    assert!((t.curvature_at(10.0) + 1.0 / R).abs() < 1e-6);
    let p = t.project(R + 3.0, 0.0, -PI / 2.0);
    assert!((p.lateral_error_m - 3.0).abs() < 1e-9, "{p:?}");
    assert!(p.heading_error_rad.abs() < 1e-2);
    assert_eq!((p.half_width_left_m, p.half_width_right_m), (6.0, 2.0));
    assert!(t.is_inside(&p));
    assert!(!t.is_inside(&t.project(R - 2.5, 0.0, 0.0)));
}

#[test]
fn global_projection_picks_the_nearer_of_two_close_branches() {
    // A hairpin: two parallel straights 10 m apart joined at the ends. A point 2 m from the
    // upper straight must project onto it even though the lower one is also near.
    let mut pts = Vec::new();
    for i in 0..=100 {
        pts.push((i as f64, 0.0));
    }
    for i in 1..20 {
        let a = -PI / 2.0 + PI * i as f64 / 20.0;
        pts.push((100.0 + 5.0 * a.cos(), 5.0 + 5.0 * a.sin()));
    }
    for i in (0..=100).rev() {
        pts.push((i as f64, 10.0));
    }
    for i in 1..20 {
        let a = PI / 2.0 + PI * i as f64 / 20.0;
        pts.push((5.0 * a.cos(), 5.0 + 5.0 * a.sin()));
    }
    let pts: Vec<TrackPoint> = pts
        .into_iter()
        .map(|(x_m, y_m)| TrackPoint {
            x_m,
            y_m,
            w_right_m: 1.0,
            w_left_m: 1.0,
        })
        .collect();
    let t = Track::from_points(&pts).unwrap();
    let p = t.project(50.0, 8.0, PI);
    assert!((p.lateral_error_m - 2.0).abs() < 1e-12, "{p:?}");
    assert!(p.s_m > t.length_m() / 2.0, "{p:?}");
    assert!(p.heading_error_rad.abs() < 1e-9);
}

#[test]
fn bundled_tracks_load_and_close() {
    for name in Track::builtin_names() {
        let t = Track::builtin(name).unwrap();
        assert!(t.length_m() > 100.0, "{name}");
        assert!(
            (t.total_turn_rad().abs() - 2.0 * PI).abs() < 1e-6,
            "{name} is not a simple loop"
        );
        // Start point projects to s = 0 with zero lateral error.
        let p0 = t.points()[0];
        let p = t.project(p0.x_m, p0.y_m, 0.0);
        assert!(
            t.signed_s_difference_m(0.0, p.s_m).abs() < 1e-9,
            "{name} {p:?}"
        );
        assert_eq!(p.half_width_right_m, p0.w_right_m);
        assert_eq!(p.half_width_left_m, p0.w_left_m);
        // Points on the centre line offset inside the bounds are inside.
        let len = t.length_m();
        for i in 0..200 {
            let s = i as f64 * len / 200.0;
            let (x, y, h) = t.point_at(s);
            let (wl, _) = t.half_widths_at(s);
            let off = 0.5 * wl;
            let q = t.project(x - off * h.sin(), y + off * h.cos(), h);
            assert!(t.is_inside(&q), "{name} s={s} {q:?}");
            assert!(q.lateral_error_m > 0.0);
        }
    }
}

#[test]
fn loaded_file_matches_builtin() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tracks");
    let a = Track::load(&dir.join("handling_track.csv")).unwrap();
    let b = Track::builtin("handling_track").unwrap();
    assert_eq!(a.points(), b.points());
}
