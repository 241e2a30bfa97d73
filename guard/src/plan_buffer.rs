//! The time-stamped command buffer between the planner and the pre-compensator (paper,
//! "Delay-aware robust tube MPC": the buffer `B` filled "from time t + t̂_c to t + t̂_c + t_h as
//! ū_[t + t̂_c + k Δt, t + t̂_c + (k+1) Δt] = ū_k").
//!
//! A plan made from the state at `t` fills the slots `[t + t̂_c + (k-1) dt, t + t̂_c + k dt)`,
//! `k = 1..N`. Writing a plan replaces everything from its start onwards and keeps what lies
//! before as history (the shift integrates through the commands already sent). A plan that is
//! written after its first slot has started is *late*: it overwrites only the part still in the
//! future, never the past the actuator has already been sent, and it is counted.
//!
//! After the end of the last plan (the end of the safe buffer) the buffer answers with the
//! minimum-risk command: the steering of the last slot held, braking at the configured rate, or,
//! when the last slot is itself a minimum-risk plan's ([`crate::minimum_risk`]), at that slot's
//! braking (friction-limited where the plan left it). So if the planner stops writing, for any
//! reason, the pre-compensator brings the car to a stop by itself.
//!
//! Storage is a vector of fixed capacity allocated once; writing never allocates.

use ipc_schema::CommandSource;
use plant::kinematic::KinematicState;

/// One command of a plan, as handed to [`PlanBuffer::write_plan`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlanCommand {
    pub steering_rad: f64,
    pub accel_mps2: f64,
    /// The speed the plan predicts during this slot (the envelope's friction limit uses it).
    pub speed_mps: f64,
}

/// The tube MPC's ancillary feedback for one slot (paper, Eq. 2: `u = ū + K (x - x̄)`): the
/// nominal states at the start and end of the slot's nominal interval (the times the plan
/// predicted them for, i.e. when the slot's command takes effect), and the gain, 2×5 with rows
/// `[a, δ]` and columns `[p_x, p_y, θ, v, δ_a]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlotFeedback {
    pub x_bar: KinematicState,
    pub x_bar_end: KinematicState,
    pub nominal_start_ns: u64,
    pub nominal_end_ns: u64,
    pub gain: [[f64; 5]; 2],
}

impl SlotFeedback {
    /// `x̄` at `t_ns`, linearly interpolated over the nominal interval (clamped to it).
    pub fn x_bar_at(&self, t_ns: u64) -> KinematicState {
        let span = self
            .nominal_end_ns
            .saturating_sub(self.nominal_start_ns)
            .max(1) as f64;
        let f = (t_ns.saturating_sub(self.nominal_start_ns) as f64 / span).clamp(0.0, 1.0);
        let (a, b) = (&self.x_bar, &self.x_bar_end);
        let l = |p: f64, q: f64| p + (q - p) * f;
        KinematicState {
            x_m: l(a.x_m, b.x_m),
            y_m: l(a.y_m, b.y_m),
            yaw_rad: a.yaw_rad + plant::track::wrap_angle_rad(b.yaw_rad - a.yaw_rad) * f,
            v_mps: l(a.v_mps, b.v_mps),
            delta_a_rad: l(a.delta_a_rad, b.delta_a_rad),
        }
    }

    /// `K (x - x̄(t))` as `(Δa, Δδ)`, heading error wrapped; `None` if not finite.
    pub fn correction(&self, x: &KinematicState, t_ns: u64) -> Option<(f64, f64)> {
        let xb = self.x_bar_at(t_ns);
        let e = [
            x.x_m - xb.x_m,
            x.y_m - xb.y_m,
            plant::track::wrap_angle_rad(x.yaw_rad - xb.yaw_rad),
            x.v_mps - xb.v_mps,
            x.delta_a_rad - xb.delta_a_rad,
        ];
        let row = |r: usize| (0..5).map(|i| self.gain[r][i] * e[i]).sum::<f64>();
        let (da, dd) = (row(0), row(1));
        (da.is_finite() && dd.is_finite()).then_some((da, dd))
    }

    fn rebase(&mut self, shift_ns: i64) {
        self.nominal_start_ns = self.nominal_start_ns.saturating_add_signed(shift_ns);
        self.nominal_end_ns = self.nominal_end_ns.saturating_add_signed(shift_ns);
    }
}

/// A buffer slot: a command valid over `[start_ns, end_ns)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slot {
    pub start_ns: u64,
    pub end_ns: u64,
    pub command: PlanCommand,
    pub source: CommandSource,
    /// The ancillary feedback of a tube-MPC plan (Plan A); `None` for Plan B.
    pub feedback: Option<SlotFeedback>,
}

/// The command the buffer holds for a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BufferedCommand {
    pub steering_rad: f64,
    pub accel_mps2: f64,
    /// Predicted speed of the slot (for the minimum-risk command: that of the last slot).
    pub speed_mps: f64,
    /// Start of the slot this command belongs to (for the minimum-risk command: the end of the
    /// safe buffer).
    pub valid_from_ns: u64,
    pub source: CommandSource,
    /// The slot's ancillary feedback (Plan A); `None` otherwise and after the safe buffer.
    pub feedback: Option<SlotFeedback>,
}

/// What a [`PlanBuffer::write_plan`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WriteOutcome {
    /// The plan's first slot had already started when it was written.
    pub late: bool,
    /// Slots (or parts of slots) written.
    pub slots_written: usize,
    /// Slots of the plan skipped because they lay wholly in the past.
    pub slots_skipped: usize,
}

/// Why a plan could not be written.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BufferError {
    #[error("slot length must be positive")]
    ZeroSlot,
    #[error("plan has non-finite command in slot {0}")]
    NonFinite(usize),
}

fn feedback_is_finite(f: &SlotFeedback) -> bool {
    let st = |x: &KinematicState| {
        [x.x_m, x.y_m, x.yaw_rad, x.v_mps, x.delta_a_rad]
            .iter()
            .all(|v| v.is_finite())
    };
    st(&f.x_bar) && st(&f.x_bar_end) && f.gain.iter().flatten().all(|g| g.is_finite())
}

/// The plan buffer. See the module docs.
#[derive(Debug, Clone)]
pub struct PlanBuffer {
    slots: Vec<Slot>,
    capacity: usize,
    history_ns: u64,
    mrm_decel_mps2: f64,
    late_plans: u64,
    plans_written: u64,
}

impl PlanBuffer {
    /// A buffer holding at most `capacity` slots, keeping `history_ns` of past slots (the shift
    /// needs at least `t_a` plus the state age), braking at `mrm_decel_mps2` (> 0) after the end.
    pub fn new(capacity: usize, history_ns: u64, mrm_decel_mps2: f64) -> Self {
        let capacity = capacity.max(1);
        Self {
            slots: Vec::with_capacity(capacity),
            capacity,
            history_ns,
            mrm_decel_mps2: mrm_decel_mps2.abs(),
            late_plans: 0,
            plans_written: 0,
        }
    }

    /// Writes a plan whose slot `k` (0-based) is `[first_start_ns + k dt, first_start_ns + (k+1) dt)`,
    /// at time `now_ns`. Past parts are never overwritten; see the module docs.
    pub fn write_plan(
        &mut self,
        first_start_ns: u64,
        dt_ns: u64,
        commands: &[PlanCommand],
        source: CommandSource,
        now_ns: u64,
    ) -> Result<WriteOutcome, BufferError> {
        self.write_plan_with_feedback(first_start_ns, dt_ns, commands, &[], source, now_ns)
    }

    /// [`PlanBuffer::write_plan`] with the ancillary feedback of each slot (`feedback[k]` for
    /// `commands[k]`; missing entries are `None`). Feedback with a non-finite gain or state is
    /// dropped (the slot's nominal command stays).
    pub fn write_plan_with_feedback(
        &mut self,
        first_start_ns: u64,
        dt_ns: u64,
        commands: &[PlanCommand],
        feedback: &[Option<SlotFeedback>],
        source: CommandSource,
        now_ns: u64,
    ) -> Result<WriteOutcome, BufferError> {
        if dt_ns == 0 {
            return Err(BufferError::ZeroSlot);
        }
        if let Some(i) = commands
            .iter()
            .position(|c| !(c.steering_rad.is_finite() && c.accel_mps2.is_finite()))
        {
            return Err(BufferError::NonFinite(i));
        }
        let late = first_start_ns < now_ns;
        let cut_ns = first_start_ns.max(now_ns);
        self.prune(now_ns);

        // Drop what the plan replaces; cut a slot that straddles the plan's start.
        let keep = self.slots.partition_point(|s| s.start_ns < cut_ns);
        self.slots.truncate(keep);
        if let Some(last) = self.slots.last_mut() {
            last.end_ns = last.end_ns.min(cut_ns);
        }

        let mut out = WriteOutcome {
            late,
            ..Default::default()
        };
        for (k, c) in commands.iter().enumerate() {
            let start = first_start_ns.saturating_add(dt_ns.saturating_mul(k as u64));
            let end = start.saturating_add(dt_ns);
            if end <= cut_ns {
                out.slots_skipped += 1;
                continue;
            }
            if self.slots.len() == self.capacity {
                if self.slots.first().is_some_and(|s| s.end_ns <= cut_ns) {
                    // Give up the oldest history before any of the new plan.
                    self.slots.remove(0);
                } else {
                    break;
                }
            }
            self.slots.push(Slot {
                start_ns: start.max(cut_ns),
                end_ns: end,
                command: *c,
                source,
                feedback: feedback
                    .get(k)
                    .copied()
                    .flatten()
                    .filter(feedback_is_finite),
            });
            out.slots_written += 1;
        }
        if late {
            self.late_plans += 1;
        }
        self.plans_written += 1;
        Ok(out)
    }

    /// The command for time `t_ns`: the slot containing it, the minimum-risk command after the
    /// end of the safe buffer (or in a gap between plans), `None` before any slot.
    pub fn command_at(&self, t_ns: u64) -> Option<BufferedCommand> {
        let i = self.slots.partition_point(|s| s.start_ns <= t_ns);
        let s = self.slots.get(i.checked_sub(1)?)?;
        Some(if t_ns < s.end_ns {
            BufferedCommand {
                steering_rad: s.command.steering_rad,
                accel_mps2: s.command.accel_mps2,
                speed_mps: s.command.speed_mps,
                valid_from_ns: s.start_ns,
                source: s.source,
                feedback: s.feedback,
            }
        } else {
            self.minimum_risk_after(s)
        })
    }

    /// The ancillary feedback whose nominal interval contains `t_ns` (the newest plan's), if
    /// any: the nominal state the plan predicted for `t_ns` and its gain.
    pub fn feedback_at(&self, t_ns: u64) -> Option<SlotFeedback> {
        self.slots
            .iter()
            .rev()
            .filter_map(|s| s.feedback)
            .find(|f| f.nominal_start_ns <= t_ns && t_ns < f.nominal_end_ns)
    }

    /// Start of the next change of command after `t_ns` (a slot boundary), if any is buffered.
    /// After the end of the safe buffer the command stays the minimum-risk one: `None`.
    pub fn next_change_after(&self, t_ns: u64) -> Option<u64> {
        let i = self.slots.partition_point(|s| s.start_ns <= t_ns);
        match i.checked_sub(1).and_then(|j| self.slots.get(j)) {
            Some(s) if t_ns < s.end_ns => Some(s.end_ns),
            // In a gap (minimum-risk) or before all slots: the next slot's start.
            _ => self.slots.get(i).map(|s| s.start_ns),
        }
    }

    /// The steering changes the buffer holds over `[from_ns, to_ns)`, as
    /// `(valid_from_ns, steering_rad)`: the slot in force at `from_ns` (if any; a gap after it
    /// holds its steering) and every slot that starts inside the interval. The envelope's rate
    /// history is seeded from this.
    pub fn steering_changes(
        &self,
        from_ns: u64,
        to_ns: u64,
    ) -> impl Iterator<Item = (u64, f64)> + '_ {
        let i = self.slots.partition_point(|s| s.start_ns <= from_ns);
        let first = i.saturating_sub(1);
        self.slots[first..]
            .iter()
            .take_while(move |s| s.start_ns < to_ns)
            .map(|s| (s.start_ns, s.command.steering_rad))
    }

    /// End of the safe buffer: the end of the last planned slot.
    pub fn safe_end_ns(&self) -> Option<u64> {
        self.slots.last().map(|s| s.end_ns)
    }

    /// Plans that were written after their first slot had started.
    pub fn late_plans(&self) -> u64 {
        self.late_plans
    }

    pub fn plans_written(&self) -> u64 {
        self.plans_written
    }

    /// Slots currently held (history and future).
    pub fn slots(&self) -> &[Slot] {
        &self.slots
    }

    pub fn mrm_decel_mps2(&self) -> f64 {
        self.mrm_decel_mps2
    }

    /// Moves every slot by `shift_ns` (the plant's timebase moved: a new epoch). Times
    /// saturate at 0 and `u64::MAX`; the order of the slots is kept.
    pub fn rebase(&mut self, shift_ns: i64) {
        for s in &mut self.slots {
            s.start_ns = s.start_ns.saturating_add_signed(shift_ns);
            s.end_ns = s.end_ns.saturating_add_signed(shift_ns);
            if let Some(f) = &mut s.feedback {
                f.rebase(shift_ns);
            }
        }
    }

    fn minimum_risk_after(&self, s: &Slot) -> BufferedCommand {
        let accel_mps2 = if s.source == CommandSource::MinimumRisk && s.command.accel_mps2 < 0.0 {
            s.command.accel_mps2
        } else {
            -self.mrm_decel_mps2
        };
        BufferedCommand {
            steering_rad: s.command.steering_rad,
            accel_mps2,
            speed_mps: s.command.speed_mps,
            valid_from_ns: s.end_ns,
            source: CommandSource::MinimumRisk,
            feedback: None,
        }
    }

    fn prune(&mut self, now_ns: u64) {
        let horizon = now_ns.saturating_sub(self.history_ns);
        // Keep the last slot even if old: it defines the minimum-risk steering.
        let n = self.slots.partition_point(|s| s.end_ns <= horizon);
        let n = n.min(self.slots.len().saturating_sub(1));
        if n > 0 {
            self.slots.drain(..n);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: u64 = 40;

    fn plan(vals: &[f64]) -> Vec<PlanCommand> {
        vals.iter()
            .map(|&v| PlanCommand {
                steering_rad: v,
                accel_mps2: 1.0,
                speed_mps: 10.0,
            })
            .collect()
    }

    fn steer(b: &PlanBuffer, t: u64) -> f64 {
        b.command_at(t).unwrap().steering_rad
    }

    #[test]
    fn slots_cover_the_plan_in_order() {
        let mut b = PlanBuffer::new(64, 1_000, 4.0);
        assert!(b.command_at(0).is_none());
        let o = b
            .write_plan(100, DT, &plan(&[1.0, 2.0, 3.0]), CommandSource::Primary, 50)
            .unwrap();
        assert_eq!(
            o,
            WriteOutcome {
                late: false,
                slots_written: 3,
                slots_skipped: 0
            }
        );
        assert!(b.command_at(99).is_none());
        assert_eq!(steer(&b, 100), 1.0);
        assert_eq!(steer(&b, 139), 1.0);
        assert_eq!(steer(&b, 140), 2.0);
        assert_eq!(steer(&b, 219), 3.0);
        assert_eq!(b.command_at(140).unwrap().valid_from_ns, 140);
        assert_eq!(b.safe_end_ns(), Some(220));
        assert_eq!(b.next_change_after(100), Some(140));
        assert_eq!(b.next_change_after(220), None);
    }

    #[test]
    fn steering_changes_cover_the_window() {
        let mut b = PlanBuffer::new(64, 1_000, 4.0);
        assert_eq!(b.steering_changes(0, 100).count(), 0);
        b.write_plan(0, DT, &plan(&[1.0, 2.0, 3.0]), CommandSource::Primary, 0)
            .unwrap();
        let c: Vec<_> = b.steering_changes(50, 100).collect();
        assert_eq!(c, vec![(40, 2.0), (80, 3.0)]);
        let c: Vec<_> = b.steering_changes(40, 80).collect();
        assert_eq!(c, vec![(40, 2.0)]);
        // After the end: the last slot still holds.
        let c: Vec<_> = b.steering_changes(500, 600).collect();
        assert_eq!(c, vec![(80, 3.0)]);
        assert_eq!(b.steering_changes(0, 0).count(), 0);
    }

    #[test]
    fn after_the_end_it_brakes_with_the_steering_held() {
        let mut b = PlanBuffer::new(64, 1_000, 4.0);
        b.write_plan(0, DT, &plan(&[0.1, 0.2]), CommandSource::Primary, 0)
            .unwrap();
        let c = b.command_at(10_000).unwrap();
        assert_eq!(c.steering_rad, 0.2);
        assert_eq!(c.accel_mps2, -4.0);
        assert_eq!(c.source, CommandSource::MinimumRisk);
        assert_eq!(c.valid_from_ns, 80);
    }

    #[test]
    fn an_on_time_plan_replaces_the_future_and_keeps_the_past() {
        let mut b = PlanBuffer::new(64, 1_000, 4.0);
        b.write_plan(
            0,
            DT,
            &plan(&[1.0, 2.0, 3.0, 4.0]),
            CommandSource::Primary,
            0,
        )
        .unwrap();
        // New plan starting mid-slot at 60 (written at 50, on time).
        let o = b
            .write_plan(60, DT, &plan(&[10.0, 20.0]), CommandSource::Backup, 50)
            .unwrap();
        assert!(!o.late);
        assert_eq!(steer(&b, 10), 1.0);
        assert_eq!(steer(&b, 59), 2.0);
        assert_eq!(steer(&b, 60), 10.0);
        assert_eq!(b.command_at(60).unwrap().source, CommandSource::Backup);
        assert_eq!(steer(&b, 100), 20.0);
        assert_eq!(b.safe_end_ns(), Some(140));
        assert_eq!(b.late_plans(), 0);
    }

    #[test]
    fn a_late_plan_overwrites_only_the_future_and_is_counted() {
        let mut b = PlanBuffer::new(64, 1_000, 4.0);
        b.write_plan(
            0,
            DT,
            &plan(&[1.0, 2.0, 3.0, 4.0]),
            CommandSource::Primary,
            0,
        )
        .unwrap();
        // The new plan's first slot [40, 80) started at 40; it arrives at 90.
        let o = b
            .write_plan(
                40,
                DT,
                &plan(&[10.0, 20.0, 30.0]),
                CommandSource::Primary,
                90,
            )
            .unwrap();
        assert!(o.late);
        assert_eq!(o.slots_skipped, 1);
        assert_eq!(o.slots_written, 2);
        // Before the arrival the old plan stays (it was already sent).
        assert_eq!(steer(&b, 50), 2.0);
        assert_eq!(steer(&b, 89), 3.0);
        // From the arrival on, the new plan's slot for that time.
        assert_eq!(steer(&b, 90), 20.0);
        assert_eq!(b.command_at(90).unwrap().valid_from_ns, 90);
        assert_eq!(steer(&b, 120), 30.0);
        assert_eq!(b.late_plans(), 1);
        assert_eq!(b.plans_written(), 2);
    }

    #[test]
    fn a_gap_between_plans_is_minimum_risk() {
        let mut b = PlanBuffer::new(64, 1_000, 3.0);
        b.write_plan(0, DT, &plan(&[0.5]), CommandSource::Primary, 0)
            .unwrap();
        b.write_plan(100, DT, &plan(&[0.7]), CommandSource::Primary, 100)
            .unwrap();
        let gap = b.command_at(60).unwrap();
        assert_eq!(gap.source, CommandSource::MinimumRisk);
        assert_eq!(gap.steering_rad, 0.5);
        assert_eq!(b.next_change_after(60), Some(100));
        assert_eq!(steer(&b, 100), 0.7);
    }

    #[test]
    fn history_is_pruned_and_capacity_is_never_exceeded() {
        let mut b = PlanBuffer::new(10, 100, 4.0);
        let cap_before = b.slots.capacity();
        for cycle in 0..1_000u64 {
            let t = cycle * DT;
            b.write_plan(t + 10, DT, &plan(&[1.0; 8]), CommandSource::Primary, t)
                .unwrap();
            assert!(b.slots().len() <= 10);
            assert!(b.slots().windows(2).all(|w| w[0].end_ns <= w[1].start_ns));
        }
        assert_eq!(b.slots.capacity(), cap_before, "no reallocation");
        // The newest plan is complete.
        assert_eq!(b.safe_end_ns(), Some(999 * DT + 10 + 8 * DT));
    }

    #[test]
    fn a_plan_longer_than_the_capacity_is_truncated_not_wrapped() {
        let mut b = PlanBuffer::new(3, 0, 4.0);
        let o = b
            .write_plan(
                0,
                DT,
                &plan(&[1.0, 2.0, 3.0, 4.0, 5.0]),
                CommandSource::Primary,
                0,
            )
            .unwrap();
        assert_eq!(o.slots_written, 3);
        assert_eq!(b.safe_end_ns(), Some(120));
    }

    #[test]
    fn bad_plans_are_refused_and_change_nothing() {
        let mut b = PlanBuffer::new(8, 0, 4.0);
        assert_eq!(
            b.write_plan(0, 0, &plan(&[1.0]), CommandSource::Primary, 0),
            Err(BufferError::ZeroSlot)
        );
        assert_eq!(
            b.write_plan(0, DT, &plan(&[1.0, f64::NAN]), CommandSource::Primary, 0),
            Err(BufferError::NonFinite(1))
        );
        assert!(b.command_at(0).is_none());
        assert_eq!(b.plans_written(), 0);
    }
}
