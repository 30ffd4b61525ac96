use super::*;

/// The emulator's realistic M-810 defaults (20 mm/s^2, 5000 mm/s^3, 5 % overshoot, 30 ms).
fn realistic() -> MotionModel {
    let r = 1.0 / 1.375;
    MotionModel::new(MotionParams {
        acceleration_mm_s2: 20.0,
        jerk_mm_s3: 5000.0,
        servo_overshoot: 0.05,
        servo_settling_time_s: 0.03,
        path_scale: [1.0, 1.0, 1.0, r, r, r],
    })
    .unwrap()
}

fn x(value: f64) -> Pose {
    [value, 0.0, 0.0, 0.0, 0.0, 0.0]
}

#[test]
fn a_plan_to_rest_ends_at_rest_exactly_at_its_distance() {
    let model = realistic();
    let limits = model.limits(2.0);
    for (v0, a0, distance) in [
        (0.0, 0.0, 1.0),
        (0.0, 0.0, 1e-4),
        (0.5, 5.0, 0.3),
        (1.0, -3.0, 2.0),
    ] {
        let plan = plan_to_rest(v0, a0, distance, &limits).unwrap();
        let (s, v, a) = run(&plan, v0, a0);
        assert!(
            (s - distance).abs() < 1e-9 * distance.max(1.0),
            "{v0} {a0} {distance}: {s}"
        );
        assert!(v.abs() < 1e-9 && a.abs() < 1e-6, "{v} {a}");
    }
    assert!(
        plan_to_rest(1.5, 0.0, 1e-3, &limits).is_none(),
        "braking at once goes further"
    );
}

#[test]
fn the_encoder_stays_within_the_limits_and_reaches_the_target() {
    let model = realistic();
    let rest = model.at_rest(&[0.0; AXES], 0.0);
    let p = model.retarget(&rest, 0.0, &x(1.0), 1.0);
    let dt = 1e-3;
    let samples: Vec<f64> = (0..2000)
        .map(|k| model.encoder(&p, k as f64 * dt)[0])
        .collect();
    let v_max = samples
        .windows(2)
        .map(|w| (w[1] - w[0]) / dt)
        .fold(0.0, f64::max);
    let a_max = samples
        .windows(3)
        .map(|w| ((w[2] - 2.0 * w[1] + w[0]) / (dt * dt)).abs())
        .fold(0.0, f64::max);
    assert!(
        v_max <= 1.0 + 1e-6 && v_max > 0.99 / model.servo_gain(),
        "{v_max}"
    );
    assert!(a_max <= 20.0 * 1.01, "{a_max}");
    assert!((p.profile_end - model.move_duration(1.0, 1.0)).abs() < 1e-12);
    assert_eq!(model.encoder(&p, p.rest_at + 1.0), x(1.0));
    assert_eq!(p.moving_axes, [true, false, false, false, false, false]);
}

#[test]
fn a_retarget_keeps_the_motion_continuous() {
    let model = realistic();
    let rest = model.at_rest(&[0.0; AXES], 0.0);
    let first = model.retarget(&rest, 0.0, &x(1.0), 1.0);
    for (t, end) in [
        (0.3, x(2.0)),
        (0.3, x(0.2)),
        (0.3, [0.5, 0.5, 0.0, 0.0, 0.0, 1.0]),
    ] {
        let second = model.retarget(&first, t, &end, 1.0);
        let before = model.encoder(&first, t);
        let after = model.encoder(&second, t);
        for i in 0..AXES {
            assert!((before[i] - after[i]).abs() < 1e-12, "{t} {end:?}");
        }
        let dt = 1e-6;
        let v_before = (model.encoder(&first, t)[0] - model.encoder(&first, t - dt)[0]) / dt;
        let v_after = (model.encoder(&second, t + dt)[0] - model.encoder(&second, t)[0]) / dt;
        assert!((v_before - v_after).abs() < 1e-3, "{v_before} {v_after}");
        assert_eq!(model.encoder(&second, second.rest_at), end);
    }
}

/// The largest |finite difference| of order 1..=3 of `pose` over `[t0, t1]`, all axes.
fn extremes(pose: impl Fn(f64) -> Pose, t0: f64, t1: f64) -> [f64; 3] {
    let dt = 1e-3;
    let poses: Vec<Pose> = (0..=((t1 - t0) / dt) as usize)
        .map(|k| pose(t0 + k as f64 * dt))
        .collect();
    let mut out = [0.0; 3];
    for i in 0..AXES {
        let mut d: Vec<f64> = poses.iter().map(|q| q[i]).collect();
        for slot in &mut out {
            d = d.windows(2).map(|w| (w[1] - w[0]) / dt).collect();
            *slot = d.iter().fold(*slot, |m: f64, x| m.max(x.abs()));
        }
    }
    out
}

fn speed(model: &MotionModel, p: &Profile, t: f64) -> f64 {
    let dt = 1e-6;
    let (a, b) = (model.encoder(p, t), model.encoder(p, t + dt));
    (0..AXES)
        .map(|i| ((b[i] - a[i]) / dt).abs())
        .fold(0.0, f64::max)
}

#[test]
fn a_retarget_further_along_the_line_keeps_the_profile() {
    let model = realistic();
    let rest = model.at_rest(&[0.0; AXES], 0.0);
    let first = model.retarget(&rest, 0.0, &x(1.0), 1.0);
    let second = model.retarget(&first, 0.3, &x(2.0), 1.0);
    // as if the move had gone to 2 mm from the start
    assert!((second.profile_end - model.move_duration(2.0, 1.0)).abs() < 1e-9);
    assert_eq!(model.encoder(&second, second.rest_at), x(2.0));
}

#[test]
fn a_retarget_just_off_the_line_goes_on_without_braking_within_the_limits() {
    let model = realistic();
    let rest = model.at_rest(&[0.0; AXES], 0.0);
    let first = model.retarget(&rest, 0.0, &x(1.0), 1.0);
    let t = 0.3;
    let end = [1.2, 0.004, -0.003, 0.0, 0.0, 0.002];
    let second = model.retarget(&first, t, &end, 1.0);
    let cruising = speed(&model, &first, t);
    assert!(cruising > 0.85, "{cruising}");
    // no braking to rest: the speed stays up until the final deceleration
    for k in 0..700 {
        let now = t + k as f64 * 1e-3;
        assert!(speed(&model, &second, now) > 0.5 * cruising, "{now}");
    }
    let remaining = model.path_length(&model.encoder(&first, t), &end);
    assert!(
        second.profile_end - t < remaining / cruising + 0.1,
        "{}",
        second.profile_end
    );
    // continuous in position and velocity at the retarget
    let (dt, before, after) = (1e-6, model.encoder(&first, t), model.encoder(&second, t));
    let (b0, a1) = (
        model.encoder(&first, t - dt),
        model.encoder(&second, t + dt),
    );
    for i in 0..AXES {
        assert!((before[i] - after[i]).abs() < 1e-12);
        assert!(((before[i] - b0[i]) / dt - (a1[i] - after[i]) / dt).abs() < 1e-3);
    }
    // within the encoder's limits (velocity 1, 20 mm/s^2, 5000 mm/s^3) across the retarget
    let encoder = |now: f64| model.encoder(if now < t { &first } else { &second }, now);
    let [v, a, j] = extremes(encoder, t - 0.05, second.rest_at);
    assert!(
        v <= 1.0 + 1e-6 && a <= 20.0 * 1.01 && j <= 5000.0 * 1.01,
        "{v} {a} {j}"
    );
    assert_eq!(model.encoder(&second, second.rest_at), end);
}

#[test]
fn a_turn_slows_to_its_corner_speed_and_goes_on_within_the_limits() {
    let model = realistic();
    let rest = model.at_rest(&[0.0; AXES], 0.0);
    let first = model.retarget(&rest, 0.0, &x(1.0), 1.0);
    let t = 0.3;
    let speed_at = |p: &Profile, k: usize| speed(&model, p, t + k as f64 * 1e-3);
    let slowest = |p: &Profile| {
        (0..400)
            .map(|k| speed_at(p, k))
            .fold(f64::INFINITY, f64::min)
    };
    // 1.4 degrees: slows to about 0.4 of the cruise, never to rest
    let gentle = [1.0, 0.018, 0.0, 0.0, 0.0, 0.0];
    let second = model.retarget(&first, t, &gentle, 1.0);
    let low = slowest(&second);
    assert!(low > 0.2 && low < 0.8, "{low}");
    let encoder = |now: f64| model.encoder(if now < t { &first } else { &second }, now);
    let [v, a, j] = extremes(encoder, t - 0.05, second.rest_at);
    assert!(
        v <= 1.0 + 1e-6 && a <= 20.0 * 1.01 && j <= 5000.0 * 1.01,
        "{v} {a} {j}"
    );
    assert_eq!(model.encoder(&second, second.rest_at), gentle);
    // a sharp turn slows nearly to rest
    let sharp = model.retarget(&first, t, &[0.5, 0.5, 0.0, 0.0, 0.0, 0.0], 1.0);
    assert!(slowest(&sharp) < 0.05, "{}", slowest(&sharp));
}

#[test]
fn a_brake_stops_short_along_the_line() {
    let model = realistic();
    let rest = model.at_rest(&[0.0; AXES], 0.0);
    let moving = model.retarget(&rest, 0.0, &x(1.0), 1.0);
    let stopped = model.brake(&moving, 0.2, 1.0);
    assert!(stopped.end[0] > model.encoder(&moving, 0.2)[0] && stopped.end[0] < 1.0);
    assert!(stopped.profile_end > 0.2 && stopped.profile_end < moving.profile_end);
}

#[test]
fn settling_comes_after_the_profile_within_the_tolerance() {
    let model = realistic();
    let rest = model.at_rest(&[0.0; AXES], 0.0);
    let p = model.retarget(&rest, 0.0, &x(1.0), 1.0);
    let tolerance = [1e-4; AXES];
    let settled = model.settled_after(&p, &tolerance);
    assert!(
        settled[0] > p.profile_end && settled[0] < p.profile_end + 0.05,
        "{settled:?}"
    );
    assert_eq!(
        settled[1], p.profile_end,
        "an axis that never moved is settled at once"
    );
    let just_before = model.encoder(&p, settled[0] - 1e-6)[0];
    assert!((just_before - 1.0).abs() > 1e-4 - 1e-8 || settled[0] == p.profile_end);
    for k in 0..200 {
        let y = model.encoder(&p, settled[0] + k as f64 * 1e-4)[0];
        assert!((y - 1.0).abs() <= 1e-4 + 1e-12, "{k}: {y}");
    }
}

#[test]
fn bad_parameters_are_refused_by_name() {
    let mut params = *realistic().params();
    params.servo_overshoot = 1.0;
    assert!(
        MotionModel::new(params)
            .unwrap_err()
            .to_string()
            .contains("servo_overshoot")
    );
    params.servo_overshoot = 0.05;
    params.jerk_mm_s3 = f64::NAN;
    assert!(
        MotionModel::new(params)
            .unwrap_err()
            .to_string()
            .contains("jerk_mm_s3")
    );
}
