//! The hexapod's motion law, as exact functions of time: the one implementation that both the
//! emulated controller (Python's `simulation.hexapod_emulator.motion`) and the continuous servo's
//! latency compensation evaluate.
//!
//! - **The reference** `r(t)`: each move is a straight line in pose space, planned along a path
//!   parameter `s` with a jerk-limited (S-curve) profile, so that the six axes start and arrive
//!   together. Path units are mm; a rotation axis counts `1 / rotation_deg_per_mm` deg as one mm
//!   (its `path_scale`), so that one set of limits serves both kinds of axis.
//! - **The encoder pose** `y(t)`: `r` through the position servo, a second-order system with the
//!   step response's overshoot and 2 % settling time (`y'' = wn^2 (r - y) - 2 zeta wn y'`). Its
//!   derivatives are bounded by the reference's times `(1 + os) / (1 - os)`, so the reference is
//!   planned at the limits divided by that gain.
//!
//! A new move while moving (assumption: PI does not document it) re-plans from the reference's
//! position, velocity and acceleration without stopping when it can: the new straight line to the
//! target starts from the current position with the current velocity's and acceleration's parts
//! along it (their Euclidean projections in path units) as its initial speed and acceleration.
//! It may do so when what the projection drops, the parts across the new line, is no more than the
//! limits change in one servo cycle of the controller ([`SERVO_CYCLE_S`], assumption: ~1 kHz, as
//! its 1 ms wave-table points suggest): velocity by at most `acceleration * cycle`, acceleration by
//! at most `jerk * cycle`, per axis. On the same line that part is zero and the profile simply
//! goes on, as a target just off it does (the continuous servo's case). For a sharper turn it
//! first slows down along its line to the corner speed at which the part across the new line is
//! half that change, then goes on the same way. Otherwise (a target behind, or one too close to
//! stop at) it brakes to rest along its line and then moves straight to the new target. The reference's position is continuous either way, its velocity
//! within that one-cycle step; the encoder, the reference through the servo, is continuous in
//! position, velocity and acceleration.
//! Everything is fixed-size (`Copy`), so planning and evaluating allocate nothing.

use crate::error::{CoreError, CoreResult};

/// Poses have six axes (X Y Z U V W; fewer used ones simply stay at zero).
pub const AXES: usize = 6;
/// Pieces of one plan: braking (3), a move to rest (7), the final rest.
pub const MAX_PIECES: usize = 11;
const BISECTIONS: usize = 80;
/// The controller's servo cycle (s, assumption): a re-plan may change the reference's velocity
/// and acceleration at once by what the acceleration and jerk limits allow in one cycle.
pub const SERVO_CYCLE_S: f64 = 1e-3;
const GRID_PER_HALF_PERIOD: f64 = 32.0;
/// Below this (mm, mm/s) the servo's ringing counts as gone.
pub const REST_MM: f64 = 1e-12;

type Pose = [f64; AXES];

/// Velocity, acceleration and jerk along the path (mm/s, mm/s^2, mm/s^3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathLimits {
    pub velocity: f64,
    pub acceleration: f64,
    pub jerk: f64,
}

/// Up to seven stretches of constant jerk: (duration s, jerk).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segments {
    items: [(f64, f64); 7],
    len: usize,
}

impl Segments {
    fn new() -> Self {
        Segments {
            items: [(0.0, 0.0); 7],
            len: 0,
        }
    }
    fn push(&mut self, duration: f64, jerk: f64) {
        self.items[self.len] = (duration, jerk);
        self.len += 1;
    }
    fn extend(&mut self, other: &Segments) {
        for &(d, j) in other.as_slice() {
            self.push(d, j);
        }
    }
    pub fn as_slice(&self) -> &[(f64, f64)] {
        &self.items[..self.len]
    }
    pub fn duration(&self) -> f64 {
        self.as_slice().iter().map(|(d, _)| d).sum()
    }
}

fn advance(s: f64, v: f64, a: f64, jerk: f64, t: f64) -> (f64, f64, f64) {
    (
        s + v * t + a * t * t / 2.0 + jerk * t.powi(3) / 6.0,
        v + a * t + jerk * t * t / 2.0,
        a + jerk * t,
    )
}

/// Path length, velocity and acceleration at the end of `segments` from (0, v0, a0).
pub fn run(segments: &Segments, v0: f64, a0: f64) -> (f64, f64, f64) {
    let (mut s, mut v, mut a) = (0.0, v0, a0);
    for &(duration, jerk) in segments.as_slice() {
        (s, v, a) = advance(s, v, a, jerk, duration);
    }
    (s, v, a)
}

/// The shortest jerk-limited change from velocity `v0` and acceleration `a0` to `v1` at zero
/// acceleration: jerk toward a peak acceleration (at most the limit), hold it, jerk back to zero.
pub fn velocity_change(v0: f64, a0: f64, v1: f64, limits: &PathLimits) -> Segments {
    let (jerk_limit, accel_limit) = (limits.jerk, limits.acceleration);
    let a0 = a0.clamp(-accel_limit, accel_limit);
    let coasting = v0 + a0 * a0.abs() / (2.0 * jerk_limit); // where bringing a0 straight to zero ends
    let mut out = Segments::new();
    if (v1 - coasting).abs() <= 1e-15 * v1.abs().max(1.0) {
        if a0 != 0.0 {
            out.push(a0.abs() / jerk_limit, -jerk_limit.copysign(a0));
        }
        return out;
    }
    let sign = if v1 > coasting { 1.0 } else { -1.0 };
    let (a_start, gain) = (a0 * sign, (v1 - v0) * sign);
    let mut peak = ((2.0 * jerk_limit * gain + a_start * a_start) / 2.0)
        .max(0.0)
        .sqrt();
    let mut hold = 0.0;
    if peak > accel_limit {
        peak = accel_limit;
        hold = (gain - (2.0 * peak * peak - a_start * a_start) / (2.0 * jerk_limit)) / peak;
    }
    out.push((peak - a_start).max(0.0) / jerk_limit, sign * jerk_limit);
    out.push(hold.max(0.0), 0.0);
    out.push(peak / jerk_limit, -sign * jerk_limit);
    out
}

/// Segments from path velocity `v0 >= 0` and acceleration `a0` that end at rest exactly
/// `distance` further on; None when braking at once already goes further.
pub fn plan_to_rest(v0: f64, a0: f64, distance: f64, limits: &PathLimits) -> Option<Segments> {
    let braking = run(&velocity_change(v0, a0, 0.0, limits), v0, a0).0;
    if braking > distance * (1.0 + 1e-12) + 1e-15 {
        return None;
    }
    let there_and_stop = |peak: f64| {
        let up = velocity_change(v0, a0, peak, limits);
        let down = velocity_change(peak, 0.0, 0.0, limits);
        let length = run(&up, v0, a0).0 + run(&down, peak, 0.0).0;
        let mut both = up;
        both.extend(&down);
        (both, length)
    };
    let (_, length) = there_and_stop(limits.velocity);
    if length <= distance {
        let mut out = velocity_change(v0, a0, limits.velocity, limits);
        out.push((distance - length) / limits.velocity, 0.0);
        out.extend(&velocity_change(limits.velocity, 0.0, 0.0, limits));
        return Some(out);
    }
    let (mut low, mut high) = (0.0, limits.velocity);
    for _ in 0..BISECTIONS {
        let middle = 0.5 * (low + high);
        if there_and_stop(middle).1 <= distance {
            low = middle;
        } else {
            high = middle;
        }
    }
    Some(there_and_stop(low).0)
}

/// What makes one hexapod's motion: path acceleration and jerk limits, the position servo's step
/// response (overshoot fraction, 2 % settling time) and the rotation axes' path scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionParams {
    pub acceleration_mm_s2: f64,
    pub jerk_mm_s3: f64,
    pub servo_overshoot: f64,
    pub servo_settling_time_s: f64,
    /// Path mm per pose unit, per axis (1 for mm; `1 / rotation_deg_per_mm` for deg).
    pub path_scale: Pose,
}

/// One stretch of constant path jerk: `r = origin + direction * s` from time `t0`, with the
/// encoder pose and velocity at `t0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Piece {
    pub t0: f64,
    origin: Pose,
    direction: Pose,
    s: f64,
    v: f64,
    a: f64,
    jerk: f64,
    y: Pose,
    y_dot: Pose,
}

/// A planned motion from `start` on (times in the caller's seconds, any origin).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    pieces: [Piece; MAX_PIECES],
    len: usize,
    pub start: f64,
    /// When the reference comes to rest (`#5` turns false).
    pub profile_end: f64,
    /// Where the reference comes to rest.
    pub end: Pose,
    /// Axes the plan moves.
    pub moving_axes: [bool; AXES],
    /// From then on the encoder is at `end` (the ringing below [`REST_MM`]).
    pub rest_at: f64,
}

impl Profile {
    pub fn moving(&self, now: f64) -> bool {
        now < self.profile_end
    }
    fn pieces(&self) -> &[Piece] {
        &self.pieces[..self.len]
    }
    fn piece(&self, now: f64) -> &Piece {
        let after = self.pieces().partition_point(|p| p.t0 <= now);
        &self.pieces[after.saturating_sub(1)]
    }
    fn last(&self) -> &Piece {
        &self.pieces[self.len - 1]
    }
}

/// The motion law for one [`MotionParams`]: plans [`Profile`]s and evaluates them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionModel {
    params: MotionParams,
    zeta: f64,
    wn: f64,
    sigma: f64,
    wd: f64,
    // particular solution of the servo for a cubic reference: y_p = r - c1 r' + c2 r'' - c3 r'''
    c1: f64,
    c2: f64,
    c3: f64,
}

#[derive(Clone, Copy)]
struct Leg {
    origin: Pose,
    direction: Pose,
    v0: f64,
    a0: f64,
    segments: Segments,
}

fn along(origin: &Pose, direction: &Pose, s: f64) -> Pose {
    std::array::from_fn(|i| origin[i] + direction[i] * s)
}

fn positive(what: &str, value: f64) -> CoreResult<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(CoreError::value(
            what,
            format!("expected a finite value > 0, got {value}"),
        ))
    }
}

impl MotionModel {
    pub fn new(params: MotionParams) -> CoreResult<Self> {
        positive("acceleration_mm_s2", params.acceleration_mm_s2)?;
        positive("jerk_mm_s3", params.jerk_mm_s3)?;
        positive("servo_settling_time_s", params.servo_settling_time_s)?;
        let os = params.servo_overshoot;
        if !(os.is_finite() && os > 0.0 && os < 1.0) {
            return Err(CoreError::value(
                "servo_overshoot",
                format!("expected a fraction in (0, 1), got {os}"),
            ));
        }
        for &scale in &params.path_scale {
            positive("path_scale", scale)?;
        }
        let log = os.ln();
        let zeta = -log / (std::f64::consts::PI.powi(2) + log * log).sqrt();
        let wn = 4.0 / (zeta * params.servo_settling_time_s);
        let (lag, inertia) = (2.0 * zeta / wn, 1.0 / (wn * wn));
        Ok(MotionModel {
            params,
            zeta,
            wn,
            sigma: zeta * wn,
            wd: wn * (1.0 - zeta * zeta).sqrt(),
            c1: lag,
            c2: lag * lag - inertia,
            c3: lag.powi(3) - 2.0 * lag * inertia,
        })
    }

    pub fn params(&self) -> &MotionParams {
        &self.params
    }
    pub fn zeta(&self) -> f64 {
        self.zeta
    }
    pub fn natural_frequency(&self) -> f64 {
        self.wn
    }
    /// `integral |h| dt`: the most the servo amplifies a velocity, acceleration or jerk.
    pub fn servo_gain(&self) -> f64 {
        let os = self.params.servo_overshoot;
        (1.0 + os) / (1.0 - os)
    }

    /// The reference's path limits at system velocity `velocity` (mm/s), the servo gain removed.
    pub fn limits(&self, velocity: f64) -> PathLimits {
        let gain = self.servo_gain();
        PathLimits {
            velocity: velocity / gain,
            acceleration: self.params.acceleration_mm_s2 / gain,
            jerk: self.params.jerk_mm_s3 / gain,
        }
    }

    /// The move's length along its path (mm).
    pub fn path_length(&self, start: &Pose, end: &Pose) -> f64 {
        (0..AXES)
            .map(|i| ((end[i] - start[i]) * self.params.path_scale[i]).abs())
            .fold(0.0, f64::max)
    }

    /// Seconds of profile for a move from rest over `distance` path mm at system velocity `velocity`.
    pub fn move_duration(&self, distance: f64, velocity: f64) -> f64 {
        if distance <= 0.0 {
            return 0.0;
        }
        plan_to_rest(0.0, 0.0, distance, &self.limits(velocity))
            .expect("a move from rest always has a plan")
            .duration()
    }

    /// At rest at `pose` from `now`.
    pub fn at_rest(&self, pose: &Pose, now: f64) -> Profile {
        let piece = Piece {
            t0: now,
            origin: *pose,
            direction: [0.0; AXES],
            s: 0.0,
            v: 0.0,
            a: 0.0,
            jerk: 0.0,
            y: *pose,
            y_dot: [0.0; AXES],
        };
        Profile {
            pieces: [piece; MAX_PIECES],
            len: 1,
            start: now,
            profile_end: now,
            end: *pose,
            moving_axes: [false; AXES],
            rest_at: now,
        }
    }

    /// Go to `end` at system velocity `velocity` from the state of `current` at `now`.
    pub fn retarget(&self, current: &Profile, now: f64, end: &Pose, velocity: f64) -> Profile {
        let limits = self.limits(velocity);
        let piece = current.piece(now);
        let (s, v, a, y, y_dot) = self.evaluate(piece, now - piece.t0);
        let mut here = along(&piece.origin, &piece.direction, s);
        let scale = &self.params.path_scale;
        let offset = |from: &Pose| -> (Pose, f64) {
            let mut o = [0.0; AXES];
            for i in 0..AXES {
                o[i] = (end[i] - from[i]) * scale[i];
            }
            (o, o.iter().fold(0.0, |m: f64, x| m.max(x.abs())))
        };
        let (mut off, mut distance) = offset(&here);
        let mut legs: [Option<Leg>; 2] = [None, None];
        if v > 0.0 || a != 0.0 {
            match self.onward(&here, &piece.direction, v, a, &off, distance, &limits) {
                Some(leg) => {
                    legs[0] = Some(leg);
                    distance = 0.0;
                }
                None => {
                    // slow down along the line to a speed the turn allows, then go on; else stop
                    let turn = self.corner_speed(&piece.direction, &off, distance, &limits);
                    let slowed = turn.and_then(|corner| {
                        let segments = velocity_change(v, a, corner.min(v), &limits);
                        let (length, v1, a1) = run(&segments, v, a);
                        let there = along(&here, &piece.direction, length);
                        let (off, distance) = offset(&there);
                        self.onward(&there, &piece.direction, v1, a1, &off, distance, &limits)
                            .map(|next| (segments, next))
                    });
                    let full_stop = velocity_change(v, a, 0.0, &limits);
                    legs[0] = Some(Leg {
                        origin: here,
                        direction: piece.direction,
                        v0: v,
                        a0: a,
                        segments: slowed.map_or(full_stop, |(segments, ..)| segments),
                    });
                    match slowed {
                        Some((_, next)) => {
                            legs[1] = Some(next);
                            distance = 0.0;
                        }
                        None => {
                            here = along(&here, &piece.direction, run(&full_stop, v, a).0);
                            (off, distance) = offset(&here);
                        }
                    }
                }
            }
        }
        if distance > 0.0 {
            let mut direction = [0.0; AXES];
            for i in 0..AXES {
                direction[i] = off[i] / distance / scale[i];
            }
            legs[1] = Some(Leg {
                origin: here,
                direction,
                v0: 0.0,
                a0: 0.0,
                segments: plan_to_rest(0.0, 0.0, distance, &limits)
                    .expect("a move from rest always has a plan"),
            });
        }
        let planned = legs.iter().any(Option::is_some);
        self.build(&legs, now, y, y_dot, if planned { end } else { &here })
    }

    /// The old and new lines' directions in path units (largest part 1) and the share of a motion
    /// along the old one that lies along the new one (Euclidean projection).
    fn turn(&self, direction: &Pose, off: &Pose, distance: f64) -> (Pose, Pose, f64) {
        let scale = &self.params.path_scale;
        let old: Pose = std::array::from_fn(|i| direction[i] * scale[i]);
        let new: Pose = std::array::from_fn(|i| off[i] / distance);
        let dot = |p: &Pose, q: &Pose| (0..AXES).map(|i| p[i] * q[i]).sum::<f64>();
        (old, new, dot(&old, &new) / dot(&new, &new))
    }

    /// The leg from `origin` that goes on from path velocity `v` and acceleration `a` along
    /// `direction` to the path offset `off` (`distance` its largest part), without stopping. None
    /// when there is no offset, the motion across the new line is more than one servo cycle's
    /// change, it points away, or the target is too close to stop at.
    #[allow(clippy::too_many_arguments)]
    fn onward(
        &self,
        origin: &Pose,
        direction: &Pose,
        v: f64,
        a: f64,
        off: &Pose,
        distance: f64,
        limits: &PathLimits,
    ) -> Option<Leg> {
        if distance <= 0.0 {
            return None;
        }
        let (old, new, share) = self.turn(direction, off, distance);
        // never faster than the limit, unless already so (VLS lowered while moving)
        let v0 = (v * share).min(v.max(limits.velocity));
        let a0 = (a * share).clamp(-limits.acceleration, limits.acceleration);
        let dropped = |before: f64, after: f64| {
            (0..AXES)
                .map(|i| (before * old[i] - after * new[i]).abs())
                .fold(0.0, f64::max)
        };
        if v0 < 0.0
            || dropped(v, v0) > limits.acceleration * SERVO_CYCLE_S
            || dropped(a, a0) > limits.jerk * SERVO_CYCLE_S
        {
            return None;
        }
        let segments = plan_to_rest(v0, a0, distance, limits)?;
        let scale = &self.params.path_scale;
        Some(Leg {
            origin: *origin,
            direction: std::array::from_fn(|i| new[i] / scale[i]),
            v0,
            a0,
            segments,
        })
    }

    /// The speed along `direction` at which turning toward the path offset `off` drops at most
    /// half of one servo cycle's velocity change (half: the slowing-down moves the corner a
    /// little); None when the new line points back.
    fn corner_speed(
        &self,
        direction: &Pose,
        off: &Pose,
        distance: f64,
        limits: &PathLimits,
    ) -> Option<f64> {
        let (old, new, share) = self.turn(direction, off, distance);
        let across = (0..AXES)
            .map(|i| (old[i] - share * new[i]).abs())
            .fold(0.0, f64::max);
        (share > 0.0 && across > 0.0).then(|| 0.5 * limits.acceleration * SERVO_CYCLE_S / across)
    }

    /// Stop as soon as the limits at `velocity` allow, along the current line.
    pub fn brake(&self, current: &Profile, now: f64, velocity: f64) -> Profile {
        let piece = current.piece(now);
        let (s, v, a, y, y_dot) = self.evaluate(piece, now - piece.t0);
        let mut here = along(&piece.origin, &piece.direction, s);
        let mut legs: [Option<Leg>; 2] = [None, None];
        if v > 0.0 || a != 0.0 {
            let segments = velocity_change(v, a, 0.0, &self.limits(velocity));
            legs[0] = Some(Leg {
                origin: here,
                direction: piece.direction,
                v0: v,
                a0: a,
                segments,
            });
            here = along(&here, &piece.direction, run(&segments, v, a).0);
        }
        self.build(&legs, now, y, y_dot, &here)
    }

    fn build(
        &self,
        legs: &[Option<Leg>],
        now: f64,
        mut y: Pose,
        mut y_dot: Pose,
        end: &Pose,
    ) -> Profile {
        let mut out = self.at_rest(end, now);
        out.len = 0;
        let mut t = now;
        let mut moving = [false; AXES];
        for leg in legs.iter().flatten() {
            let (mut s, mut v, mut a) = (0.0, leg.v0, leg.a0);
            for (m, d) in moving.iter_mut().zip(&leg.direction) {
                *m |= *d != 0.0;
            }
            for &(duration, jerk) in leg.segments.as_slice() {
                if duration <= 0.0 {
                    continue;
                }
                let piece = Piece {
                    t0: t,
                    origin: leg.origin,
                    direction: leg.direction,
                    s,
                    v,
                    a,
                    jerk,
                    y,
                    y_dot,
                };
                out.pieces[out.len] = piece;
                out.len += 1;
                (s, v, a, y, y_dot) = self.evaluate(&piece, duration);
                t += duration;
            }
        }
        out.pieces[out.len] = Piece {
            t0: t,
            origin: *end,
            direction: [0.0; AXES],
            s: 0.0,
            v: 0.0,
            a: 0.0,
            jerk: 0.0,
            y,
            y_dot,
        };
        out.len += 1;
        out.profile_end = t;
        out.moving_axes = moving;
        out.rest_at = t + self.ringing_time(&out);
        out
    }

    /// The servo's free response: error and its rate `tau` after `(e0, e0_dot)`.
    fn free_response(&self, e0: f64, e0_dot: f64, tau: f64) -> (f64, f64) {
        let (sigma, wd) = (self.sigma, self.wd);
        let (decay, cos, sin) = ((-sigma * tau).exp(), (wd * tau).cos(), (wd * tau).sin());
        let error = decay * ((cos + sigma / wd * sin) * e0 + sin / wd * e0_dot);
        let rate = decay * (-self.wn * self.wn / wd * sin * e0 + (cos - sigma / wd * sin) * e0_dot);
        (error, rate)
    }

    /// Path state (s, v, a) and encoder pose and velocity `tau` seconds into `piece`.
    fn evaluate(&self, piece: &Piece, tau: f64) -> (f64, f64, f64, Pose, Pose) {
        let (s, v, a) = advance(piece.s, piece.v, piece.a, piece.jerk, tau);
        let (c1, c2, c3) = (self.c1, self.c2, self.c3);
        let (mut error, mut rate) = ([0.0; AXES], [0.0; AXES]);
        let mut ringing = false;
        for i in 0..AXES {
            let d = piece.direction[i];
            let p0 =
                piece.origin[i] + d * (piece.s - c1 * piece.v + c2 * piece.a - c3 * piece.jerk);
            let p0_dot = d * (piece.v - c1 * piece.a + c2 * piece.jerk);
            (error[i], rate[i]) = self.free_response(piece.y[i] - p0, piece.y_dot[i] - p0_dot, tau);
            ringing |= error[i].abs() >= REST_MM || rate[i].abs() >= REST_MM;
        }
        let (mut y, mut y_dot) = ([0.0; AXES], [0.0; AXES]);
        for i in 0..AXES {
            let d = piece.direction[i];
            // the tail of the ringing, far below any resolution, is dropped
            let (e, r) = if ringing {
                (error[i], rate[i])
            } else {
                (0.0, 0.0)
            };
            y[i] = piece.origin[i] + d * (s - c1 * v + c2 * a - c3 * piece.jerk) + e;
            y_dot[i] = d * (v - c1 * a + c2 * piece.jerk) + r;
        }
        (s, v, a, y, y_dot)
    }

    /// The encoder pose of `profile` at `now` (its first piece's start state before it).
    pub fn encoder(&self, profile: &Profile, now: f64) -> Pose {
        if now >= profile.rest_at {
            return profile.end;
        }
        let piece = profile.piece(now);
        self.evaluate(piece, (now - piece.t0).max(0.0)).3
    }

    /// Per axis, the amplitude of the servo's ringing about `end` after the profile.
    fn ringing_amplitude(&self, profile: &Profile, axis: usize) -> (f64, f64, f64) {
        let last = profile.last();
        let (e0, e0_dot) = (last.y[axis] - profile.end[axis], last.y_dot[axis]);
        let amplitude = (e0 * e0 + ((e0_dot + self.sigma * e0) / self.wd).powi(2)).sqrt();
        (amplitude, e0, e0_dot)
    }

    /// How long after the profile the encoder's ringing stays above [`REST_MM`] (an upper bound).
    fn ringing_time(&self, profile: &Profile) -> f64 {
        let amplitude = (0..AXES)
            .map(|i| self.ringing_amplitude(profile, i).0)
            .fold(0.0, f64::max);
        if amplitude <= 0.0 {
            return 0.0;
        }
        let scale = self.wn.max(1.0); // the rate decays alike, scaled by at most wn
        ((amplitude * scale / REST_MM).ln() / self.sigma).max(0.0)
    }

    /// Per axis, the time after which the encoder stays within `tolerance` of the end (the last
    /// exit from it, found on a fine grid of the decaying oscillation, refined by bisection).
    pub fn settled_after(&self, profile: &Profile, tolerance: &Pose) -> [f64; AXES] {
        let t0 = profile.last().t0;
        let mut out = [t0; AXES];
        for (axis, slot) in out.iter_mut().enumerate() {
            let (amplitude, e0, e0_dot) = self.ringing_amplitude(profile, axis);
            let tol = tolerance[axis];
            if amplitude <= tol {
                continue;
            }
            let error_at = |tau: f64| self.free_response(e0, e0_dot, tau).0.abs();
            let horizon = (amplitude / tol).ln() / self.sigma;
            let step = std::f64::consts::PI / self.wd / GRID_PER_HALF_PERIOD;
            let points = ((horizon + step) / step).ceil() as usize;
            let Some(last_out) = (0..points).rev().find(|&k| error_at(k as f64 * step) > tol)
            else {
                continue;
            };
            let mut low = last_out as f64 * step;
            let mut high = low + step;
            for _ in 0..40 {
                let middle = 0.5 * (low + high);
                if error_at(middle) <= tol {
                    high = middle;
                } else {
                    low = middle;
                }
            }
            *slot = t0 + high;
        }
        out
    }
}

#[cfg(test)]
mod tests;
