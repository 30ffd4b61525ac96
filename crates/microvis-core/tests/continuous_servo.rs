//! The continuous servo engine on rendered frames: acquisition, commands only on new frames,
//! latency compensation, the frame watchdog and halt.

mod common;

use std::time::{Duration, Instant};

use common::{end_face, side_view};
use microvis_core::control::continuous::{
    Compensation, ContinuousConfig, ContinuousServo, Decision, FEATURES, Next, Status,
};
use microvis_core::control::{Clock, MonotonicClock};
use microvis_core::features::vector::{AnyImage, FeatureOptions};
use microvis_core::image::ImageView;
use microvis_core::motion::MotionParams;

const W: usize = 1224;
const H: usize = 1024;
const PERIOD_NS: i64 = 10_000_000;

struct Frames {
    face: Vec<u8>,
    side: Vec<u8>,
}

impl Frames {
    fn new() -> Self {
        Frames {
            face: end_face(W, H),
            side: side_view(W, H),
        }
    }
    fn push(&self, servo: &ContinuousServo, exposure_ns: i64) -> u64 {
        let face = AnyImage::U8(ImageView::contiguous(&self.face, W, H).unwrap());
        let side = AnyImage::U8(ImageView::contiguous(&self.side, W, H).unwrap());
        servo.mailbox().push([&face, &side, &face], exposure_ns)
    }
}

/// One DOF driven by x1: `e = 0.001 mm/px * (x1* - x1)`, the goal 10 px beyond the frames' x1.
fn config(x1: f64, compensation: Compensation) -> ContinuousConfig {
    let mut control = vec![0.0; FEATURES];
    control[0] = 0.001;
    let mut goal = [0.0; FEATURES];
    goal[0] = x1 + 10.0;
    ContinuousConfig {
        period_ns: PERIOD_NS,
        spin_ns: 100_000,
        fifo_priority: None,
        features: FeatureOptions::default(),
        dof: 1,
        control,
        goal,
        kp: vec![0.0],
        ki: vec![0.5],
        limit: vec![1.0],
        start_target: vec![2.0],
        compensation,
        watchdog_periods: 5,
        capacity: 256,
        adaptive_gain: None,
        hold_band: None,
    }
}

fn next(servo: &ContinuousServo) -> Decision {
    match servo.recv_timeout(Duration::from_secs(5)) {
        Next::Decision(d) => d,
        other => panic!("expected a decision, got {other:?}: {:?}", servo.failure()),
    }
}

/// Pushes one triple per tick (waiting for each decision, exposed at `exposure_ns`, or now) until
/// `ticks` of them were taken; every decision, in order.
fn run(
    frames: &Frames,
    servo: &ContinuousServo,
    ticks: usize,
    exposure_ns: Option<i64>,
) -> Vec<Decision> {
    let mut out: Vec<Decision> = Vec::new();
    while out.iter().filter(|d| d.status != Status::NoFrame).count() < ticks {
        frames.push(
            servo,
            exposure_ns.unwrap_or_else(|| MonotonicClock.now_ns()),
        );
        // Wait for the tick that takes it (no-frame ticks in between are recorded too).
        loop {
            let d = next(servo);
            out.push(d);
            if d.status != Status::NoFrame {
                break;
            }
        }
    }
    out
}

fn x1_of(frames: &Frames) -> f64 {
    let servo = ContinuousServo::start(config(0.0, Compensation::Off)).unwrap();
    let d = run(frames, &servo, 1, None)
        .into_iter()
        .find(|d| d.acquired)
        .unwrap();
    d.features[0]
}

#[test]
fn commands_follow_new_frames_and_compensation_removes_the_commanded_motion() {
    let frames = Frames::new();
    let x1 = x1_of(&frames);
    // The frames never change and all claim the exposure time of the start: the error seen stays
    // 0.01 mm. Without compensation the target ramps on (the loop keeps asking for motion it has
    // already commanded); referred to the exposure time, with instantaneous motion, the motion
    // commanded since is subtracted and the target settles at start + 0.01 mm.
    let instant = Compensation::Profile {
        params: MotionParams {
            acceleration_mm_s2: 1e9,
            jerk_mm_s3: 1e12,
            servo_overshoot: 0.05,
            servo_settling_time_s: 1e-5,
            path_scale: [1.0; 6],
        },
        axes: vec![0],
        velocity: 1e3,
        delay_ns: 0,
    };
    let targets = |compensation| {
        let exposure = MonotonicClock.now_ns();
        let servo = ContinuousServo::start(config(x1, compensation)).unwrap();
        let decisions = run(&frames, &servo, 12, Some(exposure));
        let first = decisions
            .iter()
            .find(|d| d.status != Status::NoFrame)
            .unwrap();
        assert!(first.acquired && first.status == Status::Command);
        let commands: Vec<&Decision> = decisions
            .iter()
            .filter(|d| d.status == Status::Command)
            .collect();
        let seqs: Vec<u64> = commands.iter().map(|d| d.frame_seq).collect();
        assert!(
            seqs.windows(2).all(|w| w[1] > w[0]),
            "a triple is used once: {seqs:?}"
        );
        for d in decisions.iter().filter(|d| d.status == Status::NoFrame) {
            assert_eq!(d.du[0], 0.0, "no command without a new frame");
        }
        for d in &commands {
            assert!((d.error[0] - 0.01).abs() < 1e-4, "{}", d.error[0]);
            assert!(d.features_ns > 0 && d.lateness_ns >= d.tick.lateness_ns);
        }
        commands.iter().map(|d| d.target[0]).collect::<Vec<f64>>()
    };
    let plain = targets(Compensation::Off);
    let compensated = targets(instant);
    let n = plain.len();
    assert!(n >= 10, "{n} commands");
    assert!(
        (plain[n - 1] - 2.0 - 0.005 * n as f64).abs() < 1e-3,
        "{plain:?}"
    );
    assert!(
        (compensated[compensated.len() - 1] - 2.01).abs() < 1e-4,
        "{compensated:?}"
    );
    assert!(
        compensated
            .windows(2)
            .all(|w| w[1] >= w[0] && w[1] <= 2.01 + 1e-4)
    );
}

#[test]
fn an_error_within_the_hold_band_holds_the_target() {
    let frames = Frames::new();
    let x1 = x1_of(&frames);
    // The frames show 0.01 mm of error: a band of 0.02 mm holds from the first decision on (the
    // target stays at the start), a band of 0.005 mm never holds.
    let decisions = |band: f64| {
        let servo = ContinuousServo::start(ContinuousConfig {
            hold_band: Some(vec![band]),
            ..config(x1, Compensation::Off)
        })
        .unwrap();
        run(&frames, &servo, 4, None)
    };
    let held = decisions(0.02);
    for d in held.iter().filter(|d| d.status != Status::NoFrame) {
        assert_eq!(d.status, Status::Hold, "{d:?}");
        assert!((d.error[0] - 0.01).abs() < 1e-4 && d.du[0] == 0.0);
        assert_eq!(d.target[0], 2.0, "the target stays");
    }
    let stepping = decisions(0.005);
    assert!(
        stepping
            .iter()
            .filter(|d| d.status != Status::NoFrame)
            .all(|d| d.status == Status::Command)
    );
}

#[test]
fn watchdog_halts_after_k_periods_without_a_frame() {
    let frames = Frames::new();
    let servo = ContinuousServo::start(config(0.0, Compensation::Off)).unwrap();
    run(&frames, &servo, 1, None);
    let started = Instant::now();
    let mut no_frame = 0;
    let last = loop {
        let d = next(&servo);
        match d.status {
            Status::NoFrame => no_frame += 1,
            _ => break d,
        }
    };
    assert_eq!(last.status, Status::Watchdog);
    assert_eq!(no_frame, 4, "the fifth period without a frame fires");
    assert!(started.elapsed() < Duration::from_millis(5 * 10 + 300));
    assert!(servo.halted());
    assert!(
        servo
            .failure()
            .unwrap()
            .contains("no new frame for 5 periods")
    );
    std::thread::sleep(Duration::from_millis(30));
    assert!(!servo.is_running());
    assert_eq!(servo.try_recv(), Next::Finished);
}

#[test]
fn a_failed_measurement_halts_the_loop() {
    let servo = ContinuousServo::start(config(0.0, Compensation::Off)).unwrap();
    let blank = vec![50u8; W * H];
    let view = AnyImage::U8(ImageView::contiguous(&blank, W, H).unwrap());
    servo
        .mailbox()
        .push([&view, &view, &view], MonotonicClock.now_ns());
    let d = loop {
        let d = next(&servo);
        if d.status != Status::NoFrame {
            break d;
        }
    };
    assert_eq!(d.status, Status::Failed);
    assert!(servo.halted());
    assert!(
        servo.failure().unwrap().contains("microscope 1"),
        "{:?}",
        servo.failure()
    );
}

#[test]
fn halt_discards_queued_decisions() {
    let servo = ContinuousServo::start(config(0.0, Compensation::Off)).unwrap();
    std::thread::sleep(Duration::from_millis(60));
    servo.halt();
    assert!(servo.halted() && !servo.is_running());
    assert_eq!(servo.try_recv(), Next::Finished);
}

#[test]
fn refuses_bad_configs() {
    let mut bad = config(0.0, Compensation::Off);
    bad.control.pop();
    let err = ContinuousServo::start(bad).err().unwrap();
    assert!(
        err.to_string().starts_with("control: expected 16 values"),
        "{err}"
    );
    let mut bad = config(0.0, Compensation::Off);
    bad.watchdog_periods = 0;
    assert!(ContinuousServo::start(bad).is_err());
    for band in [vec![0.1, 0.1], vec![-0.1], vec![f64::NAN]] {
        let bad = ContinuousConfig {
            hold_band: Some(band),
            ..config(0.0, Compensation::Off)
        };
        let err = ContinuousServo::start(bad).err().unwrap();
        assert!(err.to_string().starts_with("hold_band"), "{err}");
    }
    let mut profile = MotionParams {
        acceleration_mm_s2: 20.0,
        jerk_mm_s3: 5000.0,
        servo_overshoot: 0.05,
        servo_settling_time_s: 0.03,
        path_scale: [1.0; 6],
    };
    let with = |params, axes, velocity| {
        let compensation = Compensation::Profile {
            params,
            axes,
            velocity,
            delay_ns: 0,
        };
        let err = ContinuousServo::start(config(0.0, compensation))
            .err()
            .unwrap();
        err.to_string()
    };
    assert!(with(profile, vec![0], 0.0).starts_with("velocity:"));
    assert!(with(profile, vec![6], 1.0).starts_with("axes: expected distinct"));
    assert!(with(profile, vec![0, 1], 1.0).starts_with("axes: expected 1 values"));
    profile.servo_overshoot = 0.0;
    assert!(with(profile, vec![0], 1.0).starts_with("servo_overshoot:"));
}
