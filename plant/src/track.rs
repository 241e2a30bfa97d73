//! Closed race tracks: centre line, arc length, projection of a pose, track bounds.
//!
//! File format (see `plant/tracks/PROVENANCE.md`): one point per row,
//! `x_m, y_m, w_tr_right_m, w_tr_left_m` (widths are distances from the centre line to the
//! right and left bound), `#` starts a comment line, blank lines are ignored, and the loop is
//! closed implicitly (last point connects to the first). A last row repeating the first point
//! exactly is taken as an explicit closure and dropped.
//!
//! A track must be a track: finite coordinates within [`MAX_ABS_COORD_M`] of the origin (f64
//! keeps sub-nanometre resolution there; at 1e15 m it is an eighth of a metre and a car barely
//! moves), a width strictly greater than 0 on both sides of the centre line, a centre line
//! that encloses an area (not all points on one line) and does not cross or touch itself (a
//! figure-8 or a loop has no inside and outside). Each violation is an error naming the point
//! or line.
//!
//! The centre line is the closed polyline through the points. Projection is the exact nearest
//! point on that polyline (global, not a local search that can jump between close parts of a
//! track), accelerated by a uniform grid. Heading along the line is interpolated between the
//! vertex tangents so it is continuous in `s`; curvature is the heading change over a window,
//! so it stays smooth on tracks whose points carry rounding noise.

use std::f64::consts::PI;
use std::fmt;
use std::path::{Path, PathBuf};

/// Half-length of the arc-length window over which [`Track::curvature_at`] averages, m.
/// Wide enough to average the centimetre rounding of the bundled files over ~10 points, narrow
/// enough to keep a 15 m hairpin radius within a few percent.
pub const DEFAULT_CURVATURE_HALF_WINDOW_M: f64 = 2.5;

/// Points closer than this are duplicates (the segment between them has no direction).
const DUPLICATE_TOLERANCE_M: f64 = 1e-9;

/// Grids larger than this many cells get coarser cells instead.
const MAX_GRID_CELLS: usize = 1 << 18;

/// The largest distance of a track point from the origin, m (UTM coordinates fit; f64's
/// resolution there is about 2 nm).
pub const MAX_ABS_COORD_M: f64 = 1e7;

/// Points no farther than this share of the track's span from one line lie on it.
const COLLINEAR_TOLERANCE: f64 = 1e-9;

#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    #[error("line {line}: {message}")]
    Line { line: usize, message: String },
    #[error("point {index}: {message}")]
    Point { index: usize, message: String },
    #[error("track has {count} distinct points; at least 3 are needed")]
    TooFewPoints { count: usize },
    #[error("track file {}: {source}", path.display())]
    File {
        path: PathBuf,
        #[source]
        source: Box<TrackError>,
    },
    #[error("cannot read track file {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("unknown builtin track {name:?} (known: {known})")]
    UnknownBuiltin { name: String, known: String },
    #[error("invalid track parameter {name}: {message}")]
    Parameter { name: &'static str, message: String },
}

/// One centre-line point with the distances to the track bounds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackPoint {
    pub x_m: f64,
    pub y_m: f64,
    pub w_right_m: f64,
    pub w_left_m: f64,
}

/// A pose expressed relative to the track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// Arc length of the nearest centre-line point, in `[0, length)`.
    pub s_m: f64,
    /// Signed distance to the centre line, positive left of it (in the direction of travel).
    pub lateral_error_m: f64,
    /// `yaw - track heading at s`, wrapped to `(-pi, pi]`.
    pub heading_error_rad: f64,
    /// Distance from the centre line to the left bound at `s`.
    pub half_width_left_m: f64,
    /// Distance from the centre line to the right bound at `s`.
    pub half_width_right_m: f64,
}

/// A closed centre line with bounds. Built from a file, a string, a builtin, or points.
#[derive(Clone)]
pub struct Track {
    points: Vec<TrackPoint>,
    /// `s_at[i]` is the arc length at vertex `i`; `s_at[n]` is the lap length.
    s_at: Vec<f64>,
    seg_len: Vec<f64>,
    /// Unwrapped vertex tangent headings, `n + 1` values; the last is the first plus the net
    /// turning of one lap.
    heading_unwrapped: Vec<f64>,
    total_turn_rad: f64,
    curvature_half_window_m: f64,
    grid: Grid,
}

impl fmt::Debug for Track {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Track")
            .field("points", &self.points.len())
            .field("length_m", &self.length_m())
            .field("total_turn_rad", &self.total_turn_rad)
            .finish_non_exhaustive()
    }
}

const BUILTINS: &[(&str, &str)] = &[
    (
        "rounded_rectangle",
        include_str!("../tracks/rounded_rectangle.csv"),
    ),
    (
        "handling_track",
        include_str!("../tracks/handling_track.csv"),
    ),
    ("berlin_2018", include_str!("../tracks/berlin_2018.csv")),
    ("modena_2019", include_str!("../tracks/modena_2019.csv")),
];
const BUILTIN_NAMES: &[&str] = &[
    "rounded_rectangle",
    "handling_track",
    "berlin_2018",
    "modena_2019",
    SPEEDWAY_OVAL,
];

/// The generated builtin: a speedway-like oval ([`Track::oval`] with [`SPEEDWAY_OVAL_SPEC`]),
/// where the race car's 75 m/s is 0.9 of its friction limit in the turns (the paper's
/// Experiment C at its speed). No data file: the generator is the provenance.
pub const SPEEDWAY_OVAL: &str = "speedway_oval";

/// `(straight_m, turn_radius_m, half_width_m, spacing_m)` of [`SPEEDWAY_OVAL`]: two 900 m
/// straights, 400 m-radius turns (75 m/s there is 14.1 m/s^2, 0.9 of `mu g` = 15.7 m/s^2),
/// 6 m half-widths, a point every 2 m (4313 m a lap).
pub const SPEEDWAY_OVAL_SPEC: (f64, f64, f64, f64) = (900.0, 400.0, 6.0, 2.0);

#[derive(Clone, Copy)]
enum Origin {
    Line(usize),
    Point(usize),
}

impl Origin {
    fn error(self, message: impl Into<String>) -> TrackError {
        match self {
            Origin::Line(line) => TrackError::Line {
                line,
                message: message.into(),
            },
            Origin::Point(index) => TrackError::Point {
                index,
                message: message.into(),
            },
        }
    }
}

impl Track {
    /// Parses the track file format (module docs). Errors name the 1-based line.
    pub fn from_csv_str(text: &str) -> Result<Track, TrackError> {
        let mut points = Vec::new();
        let mut origins = Vec::new();
        let mut last_line = 0;
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            last_line = line;
            let trimmed = raw.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = trimmed.split(',').map(str::trim).collect();
            if fields.len() != 4 {
                return Err(Origin::Line(line).error(format!(
                    "expected 4 comma-separated columns (x_m, y_m, w_tr_right_m, w_tr_left_m), found {}",
                    fields.len()
                )));
            }
            const NAMES: [&str; 4] = ["x_m", "y_m", "w_tr_right_m", "w_tr_left_m"];
            let mut v = [0.0; 4];
            for (k, field) in fields.iter().enumerate() {
                v[k] = field.parse::<f64>().map_err(|_| {
                    Origin::Line(line).error(format!(
                        "column {} ({}): {:?} is not a number",
                        k + 1,
                        NAMES[k],
                        field
                    ))
                })?;
            }
            points.push(TrackPoint {
                x_m: v[0],
                y_m: v[1],
                w_right_m: v[2],
                w_left_m: v[3],
            });
            origins.push(Origin::Line(line));
        }
        if points.len() < 3 {
            return Err(Origin::Line(last_line.max(1)).error(format!(
                "track ends after {} point(s); at least 3 are needed",
                points.len()
            )));
        }
        Self::build(points, &origins)
    }

    /// Reads and parses a track file; errors name the file and line.
    pub fn load(path: &Path) -> Result<Track, TrackError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrackError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_csv_str(&text).map_err(|e| TrackError::File {
            path: path.to_path_buf(),
            source: Box::new(e),
        })
    }

    /// One of the tracks bundled in `plant/tracks/`, or the generated [`SPEEDWAY_OVAL`] (see
    /// [`Track::builtin_names`]).
    pub fn builtin(name: &str) -> Result<Track, TrackError> {
        if name == SPEEDWAY_OVAL {
            let (straight, radius, half_width, spacing) = SPEEDWAY_OVAL_SPEC;
            return Self::oval(straight, radius, half_width, spacing);
        }
        let text = BUILTINS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| *t)
            .ok_or_else(|| TrackError::UnknownBuiltin {
                name: name.to_string(),
                known: BUILTIN_NAMES.join(", "),
            })?;
        Self::from_csv_str(text).map_err(|e| TrackError::File {
            path: PathBuf::from(format!("plant/tracks/{name}.csv")),
            source: Box::new(e),
        })
    }

    pub fn builtin_names() -> &'static [&'static str] {
        BUILTIN_NAMES
    }

    /// A track through the given points (closed implicitly). Errors name the 0-based index.
    pub fn from_points(points: &[TrackPoint]) -> Result<Track, TrackError> {
        if points.len() < 3 {
            return Err(TrackError::TooFewPoints {
                count: points.len(),
            });
        }
        let origins: Vec<Origin> = (0..points.len()).map(Origin::Point).collect();
        Self::build(points.to_vec(), &origins)
    }

    /// A circle of `radius_m` centred at the origin, `n` points, counter-clockwise, starting at
    /// `(radius, 0)` heading `+y`. For tests and examples.
    pub fn circle(radius_m: f64, n: usize, half_width_m: f64) -> Result<Track, TrackError> {
        let points: Vec<TrackPoint> = (0..n)
            .map(|i| {
                let a = 2.0 * PI * i as f64 / n as f64;
                TrackPoint {
                    x_m: radius_m * a.cos(),
                    y_m: radius_m * a.sin(),
                    w_right_m: half_width_m,
                    w_left_m: half_width_m,
                }
            })
            .collect();
        Self::from_points(&points)
    }

    /// A closed oval: two straights of `straight_m` joined by half circles of `turn_radius_m`
    /// (no transition spiral: the curvature steps from 0 to `1 / R`, as on the issue's
    /// speedway), `half_width_m` either side, points about `spacing_m` apart along the centre
    /// line. Counter-clockwise, starting at the beginning of the bottom straight at
    /// `(0, -R)` heading `+x`. Errors name the bad argument as point 0.
    pub fn oval(
        straight_m: f64,
        turn_radius_m: f64,
        half_width_m: f64,
        spacing_m: f64,
    ) -> Result<Track, TrackError> {
        for (name, v) in [
            ("straight_m", straight_m),
            ("turn_radius_m", turn_radius_m),
            ("half_width_m", half_width_m),
            ("spacing_m", spacing_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Origin::Point(0)
                    .error(format!("oval: {name} = {v} must be a finite number > 0")));
            }
        }
        let r = turn_radius_m;
        let n_straight = (straight_m / spacing_m).ceil().max(1.0) as usize;
        let n_turn = (PI * r / spacing_m).ceil().max(3.0) as usize;
        let mut points = Vec::with_capacity(2 * (n_straight + n_turn));
        let mut push = |x_m: f64, y_m: f64| {
            points.push(TrackPoint {
                x_m,
                y_m,
                w_right_m: half_width_m,
                w_left_m: half_width_m,
            })
        };
        // Bottom straight (heading +x), right turn centre (straight, 0), top straight (heading
        // -x), left turn centre (0, 0).
        for i in 0..n_straight {
            push(straight_m * i as f64 / n_straight as f64, -r);
        }
        for i in 0..n_turn {
            let a = -PI / 2.0 + PI * i as f64 / n_turn as f64;
            push(straight_m + r * a.cos(), r * a.sin());
        }
        for i in 0..n_straight {
            push(straight_m * (1.0 - i as f64 / n_straight as f64), r);
        }
        for i in 0..n_turn {
            let a = PI / 2.0 + PI * i as f64 / n_turn as f64;
            push(r * a.cos(), r * a.sin());
        }
        Self::from_points(&points)
    }

    fn build(mut points: Vec<TrackPoint>, origins: &[Origin]) -> Result<Track, TrackError> {
        for (p, o) in points.iter().zip(origins) {
            if !(p.x_m.is_finite()
                && p.y_m.is_finite()
                && p.w_right_m.is_finite()
                && p.w_left_m.is_finite())
            {
                return Err(o.error("non-finite value"));
            }
            if p.x_m.abs() > MAX_ABS_COORD_M || p.y_m.abs() > MAX_ABS_COORD_M {
                return Err(o.error(format!(
                    "coordinates ({}, {}) m are beyond {MAX_ABS_COORD_M:e} m of the origin (shift the track near the origin)",
                    p.x_m, p.y_m
                )));
            }
            if !(p.w_right_m > 0.0 && p.w_left_m > 0.0) {
                return Err(o.error(format!(
                    "track width must be > 0 on both sides of the centre line (right {}, left {})",
                    p.w_right_m, p.w_left_m
                )));
            }
        }
        for i in 1..points.len() {
            if dist(&points[i - 1], &points[i]) <= DUPLICATE_TOLERANCE_M {
                return Err(
                    origins[i].error("duplicate of the previous point (zero-length segment)")
                );
            }
        }
        let last = points.len() - 1;
        if dist(&points[last], &points[0]) <= DUPLICATE_TOLERANCE_M {
            // Explicit closure: the loop closes anyway.
            points.pop();
        }
        if points.len() < 3 {
            return Err(origins[origins.len() - 1].error(format!(
                "track has {} distinct point(s); at least 3 are needed",
                points.len()
            )));
        }

        let n = points.len();
        let mut seg_len = Vec::with_capacity(n);
        let mut seg_heading = Vec::with_capacity(n);
        let mut s_at = Vec::with_capacity(n + 1);
        s_at.push(0.0);
        for i in 0..n {
            let a = &points[i];
            let b = &points[(i + 1) % n];
            let (dx, dy) = (b.x_m - a.x_m, b.y_m - a.y_m);
            let len = dx.hypot(dy);
            seg_len.push(len);
            seg_heading.push(dy.atan2(dx));
            s_at.push(s_at[i] + len);
        }
        // Vertex tangent: bisector of the incoming and outgoing segment directions.
        let vertex_heading: Vec<f64> = (0..n)
            .map(|i| {
                let h_in = seg_heading[(i + n - 1) % n];
                let h_out = seg_heading[i];
                h_in + 0.5 * wrap_angle_rad(h_out - h_in)
            })
            .collect();
        let mut heading_unwrapped = Vec::with_capacity(n + 1);
        heading_unwrapped.push(vertex_heading[0]);
        for i in 0..n {
            let next = vertex_heading[(i + 1) % n];
            let prev = heading_unwrapped[i];
            heading_unwrapped.push(prev + wrap_angle_rad(next - vertex_heading[i]));
        }
        let total_turn_rad = heading_unwrapped[n] - heading_unwrapped[0];
        let length = s_at[n];
        // All points on one line: the farthest point from the first spans the line; every
        // point's distance from it is then rounding (relative to the span).
        let p0 = &points[0];
        let far = points
            .iter()
            .max_by(|a, b| dist(p0, a).total_cmp(&dist(p0, b)))
            .unwrap_or(p0);
        let span = dist(p0, far);
        let off_line = points
            .iter()
            .map(|p| {
                ((far.x_m - p0.x_m) * (p.y_m - p0.y_m) - (far.y_m - p0.y_m) * (p.x_m - p0.x_m))
                    .abs()
                    / span
            })
            .fold(0.0, f64::max);
        if off_line <= COLLINEAR_TOLERANCE * span {
            return Err(origins[0].error(format!(
                "the centre line encloses no area: its points lie on one line (at most {off_line:e} m off it over {span} m)"
            )));
        }
        let grid = Grid::new(&points, length / n as f64);
        if let Some((i, j)) = grid.first_crossing(&points) {
            return Err(origins[j].error(format!(
                "the centre line crosses or touches itself: segment {i}-{} meets segment {j}-{} (a figure-8 or a loop is not a track)",
                (i + 1) % n,
                (j + 1) % n
            )));
        }
        Ok(Track {
            points,
            s_at,
            seg_len,
            heading_unwrapped,
            total_turn_rad,
            curvature_half_window_m: DEFAULT_CURVATURE_HALF_WINDOW_M.min(length / 8.0),
            grid,
        })
    }

    /// Sets the half-length of the arc-length window used by [`Track::curvature_at`].
    pub fn with_curvature_half_window_m(mut self, half_window_m: f64) -> Result<Track, TrackError> {
        if !(half_window_m.is_finite()
            && half_window_m > 0.0
            && half_window_m <= self.length_m() / 2.0)
        {
            return Err(TrackError::Parameter {
                name: "curvature_half_window_m",
                message: format!(
                    "{half_window_m} is not in (0, half the lap length {}]",
                    self.length_m() / 2.0
                ),
            });
        }
        self.curvature_half_window_m = half_window_m;
        Ok(self)
    }

    /// Lap length along the centre line, m.
    pub fn length_m(&self) -> f64 {
        self.s_at[self.points.len()]
    }

    /// Centre-line points as loaded (without an explicit closing duplicate).
    pub fn points(&self) -> &[TrackPoint] {
        &self.points
    }

    /// Net heading change over one lap: `+2 pi` for a counter-clockwise simple loop.
    pub fn total_turn_rad(&self) -> f64 {
        self.total_turn_rad
    }

    /// `s` wrapped into `[0, length)`.
    pub fn wrap_s(&self, s_m: f64) -> f64 {
        let len = self.length_m();
        let w = s_m.rem_euclid(len);
        if w >= len {
            0.0
        } else {
            w
        }
    }

    /// Shortest signed arc length from `from_m` to `to_m` along the loop, in `(-L/2, L/2]`.
    pub fn signed_s_difference_m(&self, from_m: f64, to_m: f64) -> f64 {
        let len = self.length_m();
        let d = (to_m - from_m).rem_euclid(len);
        if d > 0.5 * len {
            d - len
        } else {
            d
        }
    }

    /// Global nearest point on the centre line to `(x_m, y_m)`, and the pose relative to it.
    /// Non-finite input gives NaN errors (and `s = 0`) rather than a panic.
    pub fn project(&self, x_m: f64, y_m: f64, yaw_rad: f64) -> Projection {
        if !(x_m.is_finite() && y_m.is_finite()) {
            let (l, r) = self.half_widths_at(0.0);
            return Projection {
                s_m: 0.0,
                lateral_error_m: f64::NAN,
                heading_error_rad: f64::NAN,
                half_width_left_m: l,
                half_width_right_m: r,
            };
        }
        let best = self.grid.nearest(&self.points, x_m, y_m);
        let i = best.segment;
        let n = self.points.len();
        let a = &self.points[i];
        let b = &self.points[(i + 1) % n];
        let (dx, dy) = (b.x_m - a.x_m, b.y_m - a.y_m);
        let cross = dx * (y_m - a.y_m) - dy * (x_m - a.x_m);
        let dist = best.dist2.sqrt();
        let lateral = if cross < 0.0 { -dist } else { dist };
        let s = self.wrap_s(self.s_at[i] + best.t * self.seg_len[i]);
        let heading = self.heading_at_segment(i, best.t);
        Projection {
            s_m: s,
            lateral_error_m: lateral,
            heading_error_rad: wrap_angle_rad(yaw_rad - heading),
            half_width_left_m: lerp(a.w_left_m, b.w_left_m, best.t),
            half_width_right_m: lerp(a.w_right_m, b.w_right_m, best.t),
        }
    }

    /// Centre-line point and heading at arc length `s_m` (wrapped modulo the length),
    /// linearly interpolated: `(x_m, y_m, heading_rad)`, heading in `(-pi, pi]`.
    pub fn point_at(&self, s_m: f64) -> (f64, f64, f64) {
        let (i, t) = self.locate(s_m);
        let n = self.points.len();
        let a = &self.points[i];
        let b = &self.points[(i + 1) % n];
        (
            lerp(a.x_m, b.x_m, t),
            lerp(a.y_m, b.y_m, t),
            wrap_angle_rad(self.heading_at_segment(i, t)),
        )
    }

    /// `(left, right)` distances from the centre line to the bounds at `s_m`.
    pub fn half_widths_at(&self, s_m: f64) -> (f64, f64) {
        let (i, t) = self.locate(s_m);
        let a = &self.points[i];
        let b = &self.points[(i + 1) % self.points.len()];
        (
            lerp(a.w_left_m, b.w_left_m, t),
            lerp(a.w_right_m, b.w_right_m, t),
        )
    }

    /// Whether the projected pose lies between the bounds (inclusive).
    pub fn is_inside(&self, p: &Projection) -> bool {
        p.lateral_error_m <= p.half_width_left_m && p.lateral_error_m >= -p.half_width_right_m
    }

    /// Signed centre-line curvature at `s_m`, 1/m, positive turning left: the heading change
    /// over `[s - w, s + w]` divided by `2 w` (a moving average of the curvature with half
    /// window `w`, see [`DEFAULT_CURVATURE_HALF_WINDOW_M`]). Exact on a circle.
    pub fn curvature_at(&self, s_m: f64) -> f64 {
        let w = self.curvature_half_window_m;
        (self.heading_continuous(s_m + w) - self.heading_continuous(s_m - w)) / (2.0 * w)
    }

    /// Heading unwrapped across laps: continuous in `s`, gains `total_turn` per lap.
    fn heading_continuous(&self, s_m: f64) -> f64 {
        let len = self.length_m();
        let laps = (s_m / len).floor();
        let (i, t) = self.locate(s_m - laps * len);
        self.heading_at_segment(i, t) + laps * self.total_turn_rad
    }

    fn heading_at_segment(&self, i: usize, t: f64) -> f64 {
        lerp(self.heading_unwrapped[i], self.heading_unwrapped[i + 1], t)
    }

    /// Segment index and fraction along it for arc length `s_m` (wrapped).
    fn locate(&self, s_m: f64) -> (usize, f64) {
        let n = self.points.len();
        let s = if s_m.is_finite() {
            self.wrap_s(s_m)
        } else {
            0.0
        };
        // First vertex with s_at > s, minus one.
        let i = self.s_at[..n]
            .partition_point(|&v| v <= s)
            .saturating_sub(1);
        let t = ((s - self.s_at[i]) / self.seg_len[i]).clamp(0.0, 1.0);
        (i, t)
    }
}

/// Wraps an angle to `(-pi, pi]`.
pub fn wrap_angle_rad(a: f64) -> f64 {
    let r = a.rem_euclid(2.0 * PI);
    if r > PI {
        r - 2.0 * PI
    } else {
        r
    }
}

fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

fn dist(a: &TrackPoint, b: &TrackPoint) -> f64 {
    (b.x_m - a.x_m).hypot(b.y_m - a.y_m)
}

#[derive(Clone, Copy)]
struct Nearest {
    segment: usize,
    t: f64,
    dist2: f64,
}

/// Whether segments `i` and `j` (from each point to the next, closed) share a point.
fn segments_meet(points: &[TrackPoint], i: usize, j: usize) -> bool {
    let n = points.len();
    let p = |k: usize| (points[k % n].x_m, points[k % n].y_m);
    let (a, b, c, d) = (p(i), p(i + 1), p(j), p(j + 1));
    let orient = |p: (f64, f64), q: (f64, f64), r: (f64, f64)| {
        (q.0 - p.0) * (r.1 - p.1) - (q.1 - p.1) * (r.0 - p.0)
    };
    let on = |p: (f64, f64), q: (f64, f64), r: (f64, f64)| {
        r.0 >= p.0.min(q.0) && r.0 <= p.0.max(q.0) && r.1 >= p.1.min(q.1) && r.1 <= p.1.max(q.1)
    };
    let (o1, o2, o3, o4) = (
        orient(a, b, c),
        orient(a, b, d),
        orient(c, d, a),
        orient(c, d, b),
    );
    if ((o1 > 0.0 && o2 < 0.0) || (o1 < 0.0 && o2 > 0.0))
        && ((o3 > 0.0 && o4 < 0.0) || (o3 < 0.0 && o4 > 0.0))
    {
        return true;
    }
    (o1 == 0.0 && on(a, b, c))
        || (o2 == 0.0 && on(a, b, d))
        || (o3 == 0.0 && on(c, d, a))
        || (o4 == 0.0 && on(c, d, b))
}

/// Squared distance from `(x, y)` to segment `i` and the fraction of the foot point.
fn segment_distance(points: &[TrackPoint], i: usize, x: f64, y: f64) -> Nearest {
    let a = &points[i];
    let b = &points[(i + 1) % points.len()];
    let (dx, dy) = (b.x_m - a.x_m, b.y_m - a.y_m);
    let (qx, qy) = (x - a.x_m, y - a.y_m);
    let t = ((qx * dx + qy * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
    let (ex, ey) = (qx - t * dx, qy - t * dy);
    Nearest {
        segment: i,
        t,
        dist2: ex * ex + ey * ey,
    }
}

/// Uniform grid over the track's bounding box (plus a margin); each cell lists the segments
/// whose bounding box touches it, in compressed-row form.
#[derive(Clone)]
struct Grid {
    origin_x: f64,
    origin_y: f64,
    cell_m: f64,
    nx: usize,
    ny: usize,
    cell_start: Vec<u32>,
    items: Vec<u32>,
}

impl Grid {
    fn new(points: &[TrackPoint], mean_seg_m: f64) -> Grid {
        let n = points.len();
        let (mut min_x, mut min_y, mut max_x, mut max_y) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        let mut max_w: f64 = 0.0;
        for p in points {
            min_x = min_x.min(p.x_m);
            min_y = min_y.min(p.y_m);
            max_x = max_x.max(p.x_m);
            max_y = max_y.max(p.y_m);
            max_w = max_w.max(p.w_left_m).max(p.w_right_m);
        }
        let extent = (max_x - min_x).max(max_y - min_y);
        // A few segments per cell keeps both the per-cell lists and the ring count small.
        let mut cell_m = (2.0 * mean_seg_m).max(extent / 1024.0);
        let margin = max_w.max(cell_m) + cell_m;
        let dims = |c: f64| {
            (
                (((max_x - min_x) + 2.0 * margin) / c).ceil() as usize + 1,
                (((max_y - min_y) + 2.0 * margin) / c).ceil() as usize + 1,
            )
        };
        let (mut nx, mut ny) = dims(cell_m);
        while nx * ny > MAX_GRID_CELLS {
            cell_m *= 2.0;
            (nx, ny) = dims(cell_m);
        }
        let origin_x = min_x - margin;
        let origin_y = min_y - margin;
        let cell_of = |v: f64, o: f64, dim: usize| {
            (((v - o) / cell_m).floor().max(0.0) as usize).min(dim - 1)
        };
        let mut ranges = Vec::with_capacity(n);
        let mut counts = vec![0u32; nx * ny];
        for i in 0..n {
            let a = &points[i];
            let b = &points[(i + 1) % n];
            let (cx0, cx1) = (
                cell_of(a.x_m.min(b.x_m), origin_x, nx),
                cell_of(a.x_m.max(b.x_m), origin_x, nx),
            );
            let (cy0, cy1) = (
                cell_of(a.y_m.min(b.y_m), origin_y, ny),
                cell_of(a.y_m.max(b.y_m), origin_y, ny),
            );
            for cy in cy0..=cy1 {
                for cx in cx0..=cx1 {
                    counts[cy * nx + cx] += 1;
                }
            }
            ranges.push((cx0, cx1, cy0, cy1));
        }
        let mut cell_start = Vec::with_capacity(nx * ny + 1);
        cell_start.push(0u32);
        for c in &counts {
            let last = *cell_start.last().unwrap_or(&0);
            cell_start.push(last + c);
        }
        let mut fill = cell_start.clone();
        let mut items = vec![0u32; *cell_start.last().unwrap_or(&0) as usize];
        for (i, &(cx0, cx1, cy0, cy1)) in ranges.iter().enumerate() {
            for cy in cy0..=cy1 {
                for cx in cx0..=cx1 {
                    let c = cy * nx + cx;
                    items[fill[c] as usize] = i as u32;
                    fill[c] += 1;
                }
            }
        }
        Grid {
            origin_x,
            origin_y,
            cell_m,
            nx,
            ny,
            cell_start,
            items,
        }
    }

    /// Two segments that are not neighbours and meet (cross, touch or overlap), if any:
    /// `(i, j)` with `i < j`, the smallest `j` first. Segments that meet share a cell, so only
    /// pairs within a cell are tested.
    fn first_crossing(&self, points: &[TrackPoint]) -> Option<(usize, usize)> {
        let n = points.len();
        let mut best: Option<(usize, usize)> = None;
        for c in 0..self.nx * self.ny {
            let items = &self.items[self.cell_start[c] as usize..self.cell_start[c + 1] as usize];
            for (k, &a) in items.iter().enumerate() {
                for &b in &items[k + 1..] {
                    let (i, j) = (a.min(b) as usize, a.max(b) as usize);
                    // Neighbours share a vertex by construction.
                    if j == i + 1 || (i == 0 && j == n - 1) {
                        continue;
                    }
                    if best.is_some_and(|(_, bj)| bj <= j) {
                        continue;
                    }
                    if segments_meet(points, i, j) {
                        best = Some((i, j));
                    }
                }
            }
        }
        best
    }

    fn nearest(&self, points: &[TrackPoint], x: f64, y: f64) -> Nearest {
        let fx = ((x - self.origin_x) / self.cell_m).floor();
        let fy = ((y - self.origin_y) / self.cell_m).floor();
        if !(fx >= 0.0 && fy >= 0.0 && fx < self.nx as f64 && fy < self.ny as f64) {
            // Far off the track (outside the grid margin): rare, so scan everything.
            return (1..points.len()).fold(segment_distance(points, 0, x, y), |best, i| {
                let c = segment_distance(points, i, x, y);
                if c.dist2 < best.dist2 {
                    c
                } else {
                    best
                }
            });
        }
        let (qx, qy) = (fx as i64, fy as i64);
        let mut best = Nearest {
            segment: 0,
            t: 0.0,
            dist2: f64::INFINITY,
        };
        let max_r = self.nx.max(self.ny) as i64;
        for r in 0..=max_r {
            let y0 = (qy - r).max(0);
            let y1 = (qy + r).min(self.ny as i64 - 1);
            for cy in y0..=y1 {
                let full_row = (cy - qy).abs() == r;
                let mut visit = |cx: i64| {
                    if cx < 0 || cx >= self.nx as i64 {
                        return;
                    }
                    let c = cy as usize * self.nx + cx as usize;
                    for &seg in
                        &self.items[self.cell_start[c] as usize..self.cell_start[c + 1] as usize]
                    {
                        let cand = segment_distance(points, seg as usize, x, y);
                        if cand.dist2 < best.dist2
                            || (cand.dist2 == best.dist2 && cand.segment < best.segment)
                        {
                            best = cand;
                        }
                    }
                };
                if full_row {
                    for cx in (qx - r)..=(qx + r) {
                        visit(cx);
                    }
                } else {
                    visit(qx - r);
                    if r > 0 {
                        visit(qx + r);
                    }
                }
            }
            // Every segment not yet seen lies outside the square of searched cells (or
            // nowhere, on a side where that square already reaches the grid's edge), so it is
            // at least as far as the nearest open side of the square.
            let c = self.cell_m;
            let open = |lo_cell: i64, hi_cell: i64, v: f64, origin: f64, n: usize| {
                let lo = if lo_cell <= 0 {
                    f64::INFINITY
                } else {
                    v - (origin + lo_cell as f64 * c)
                };
                let hi = if hi_cell >= n as i64 - 1 {
                    f64::INFINITY
                } else {
                    origin + (hi_cell + 1) as f64 * c - v
                };
                lo.min(hi)
            };
            let reach = open(qx - r, qx + r, x, self.origin_x, self.nx).min(open(
                qy - r,
                qy + r,
                y,
                self.origin_y,
                self.ny,
            ));
            if best.dist2 <= reach * reach {
                break;
            }
        }
        if best.dist2.is_infinite() {
            // Cannot happen (every segment is in some cell), but never return garbage.
            return segment_distance(points, 0, x, y);
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_projection_is_radial() {
        let r = 50.0;
        let track = Track::circle(r, 720, 4.0).unwrap();
        let chord_sag = r * (1.0 - (PI / 720.0).cos());
        for &(x, y) in &[(53.0, 0.0), (0.0, 47.0), (-30.0, -30.0), (10.0, 45.0)] {
            let p = track.project(x, y, 0.0);
            let radial = f64::hypot(x, y);
            // Positive left of a counter-clockwise circle is towards the centre.
            assert!(
                (p.lateral_error_m - (r - radial)).abs() < chord_sag + 1e-9,
                "{p:?}"
            );
        }
    }

    #[test]
    fn grid_matches_brute_force() {
        let track = Track::builtin("berlin_2018").unwrap();
        let pts = track.points();
        let mut seed = 12345u64;
        for _ in 0..2000 {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let v = (seed >> 11) as f64 / (1u64 << 53) as f64;
            let x = -100.0 + u * 600.0;
            let y = -300.0 + v * 700.0;
            let g = track.grid.nearest(pts, x, y);
            let brute = (0..pts.len())
                .map(|i| segment_distance(pts, i, x, y).dist2)
                .fold(f64::INFINITY, f64::min);
            assert_eq!(g.dist2, brute, "at ({x}, {y})");
        }
    }

    #[test]
    fn the_speedway_oval_has_its_straights_and_turns() {
        let t = Track::builtin(SPEEDWAY_OVAL).unwrap();
        let (straight, r, w, _) = SPEEDWAY_OVAL_SPEC;
        let expected = 2.0 * straight + 2.0 * PI * r;
        // The polyline chords cut the arcs by a hair (2 m chords on a 400 m radius).
        assert!((t.length_m() - expected).abs() < 0.01, "{}", t.length_m());
        assert!((t.total_turn_rad() - 2.0 * PI).abs() < 1e-9);
        // Mid-straight: no curvature; mid-turn: 1 / R; 6 m either side everywhere.
        assert!(t.curvature_at(straight / 2.0).abs() < 1e-9);
        let mid_turn = straight + PI * r / 2.0;
        assert!(
            (t.curvature_at(mid_turn) - 1.0 / r).abs() < 1e-2 / r,
            "{}",
            t.curvature_at(mid_turn)
        );
        assert_eq!(t.half_widths_at(mid_turn), (w, w));
        let (x, y, yaw) = t.point_at(0.0);
        assert!(
            x.abs() < 1e-9 && (y + r).abs() < 1e-9 && yaw.abs() < 0.01,
            "{yaw}"
        );
        assert!(Track::oval(900.0, f64::NAN, 6.0, 2.0).is_err());
        assert!(Track::oval(900.0, 400.0, 0.0, 2.0).is_err());
    }
}
