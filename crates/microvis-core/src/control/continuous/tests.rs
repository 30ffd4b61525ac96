use super::*;

fn image(value: u8) -> Vec<u8> {
    vec![value; 4 * 3]
}

fn push(mailbox: &FrameMailbox, value: u8, exposure_ns: i64) -> u64 {
    let data = image(value);
    let view = AnyImage::U8(ImageView::contiguous(&data, 4, 3).unwrap());
    mailbox.push([&view, &view, &view], exposure_ns)
}

fn first_pixel(triple: &FrameTriple) -> u8 {
    match &triple.frames[1].pixels {
        Pixels::U8(d) => d[0],
        Pixels::U16(_) => unreachable!(),
    }
}

#[test]
fn mailbox_gives_the_newest_triple_once_and_counts_the_skipped() {
    let mailbox = FrameMailbox::default();
    let mut mine = FrameTriple::empty();
    assert!(!mailbox.take(&mut mine), "nothing pushed yet");
    push(&mailbox, 1, 10);
    push(&mailbox, 2, 20);
    assert_eq!(push(&mailbox, 3, 30), 3);
    assert!(mailbox.take(&mut mine));
    assert_eq!((mine.seq, mine.exposure_ns, first_pixel(&mine)), (3, 30, 3));
    assert_eq!(
        mailbox.skipped(),
        2,
        "triples 1 and 2 were replaced before any take"
    );
    assert!(
        !mailbox.take(&mut mine),
        "a taken triple is never given again"
    );
    assert_eq!(
        mine.seq, 3,
        "a failed take leaves the consumer's triple alone"
    );
    push(&mailbox, 4, 40);
    assert!(mailbox.take(&mut mine));
    assert_eq!((mine.seq, first_pixel(&mine)), (4, 4));
    assert_eq!((mailbox.pushed(), mailbox.skipped()), (4, 2));
}

#[test]
fn mailbox_rows_are_copied_without_their_stride() {
    let data: Vec<u16> = (0..12).collect();
    let strided = AnyImage::U16(ImageView::new(&data, 3, 3, 4).unwrap());
    let mailbox = FrameMailbox::default();
    mailbox.push([&strided, &strided, &strided], 0);
    let mut mine = FrameTriple::empty();
    assert!(mailbox.take(&mut mine));
    assert_eq!(
        mine.frames[0].pixels,
        Pixels::U16(vec![0, 1, 2, 4, 5, 6, 8, 9, 10])
    );
}

fn law() -> MotionModel {
    MotionModel::new(MotionParams {
        acceleration_mm_s2: 20.0,
        jerk_mm_s3: 5000.0,
        servo_overshoot: 0.05,
        servo_settling_time_s: 0.03,
        path_scale: [1.0; AXES],
    })
    .unwrap()
}

const S: i64 = 1_000_000_000;

#[test]
fn the_commanded_motion_follows_the_motion_law() {
    // Two DOFs (X, Y) at 1 mm/s: what the law plans, shifted by the epoch and the delay.
    let model = law();
    let delay = 2_000_000;
    let mut c = Commanded::new(model, &[0, 1], 1.0, delay, &[0.0, 0.0], 5 * S);
    c.command(6 * S, &[1.0, 0.5]);
    let plan = model.retarget(
        &model.at_rest(&[0.0; AXES], 0.0),
        1.002,
        &[1.0, 0.5, 0.0, 0.0, 0.0, 0.0],
        1.0,
    );
    let mut p = [0.0; 2];
    c.at(5 * S + 500_000_000, &mut p);
    assert_eq!(p, [0.0, 0.0], "at rest before the command");
    for t in [1.1, 1.5, 2.0] {
        c.at(5 * S + (t * 1e9) as i64, &mut p);
        let want = model.encoder(&plan, t);
        assert!(
            (p[0] - want[0]).abs() < 1e-9 && (p[1] - want[1]).abs() < 1e-9,
            "{t}: {p:?}"
        );
        assert!(
            (p[1] - 0.5 * p[0]).abs() < 1e-3,
            "a straight line: both axes together"
        );
    }
    // Re-planned from its state at the new command: continuous there.
    c.at(5 * S + 1_400_000_000 + delay, &mut p);
    let before = p;
    c.command(5 * S + 1_400_000_000, &[0.0, 0.0]);
    c.at(5 * S + 1_400_000_000 + delay, &mut p);
    assert!((p[0] - before[0]).abs() < 1e-12 && (p[1] - before[1]).abs() < 1e-12);
    c.at(60 * S, &mut p);
    assert_eq!(p, [0.0, 0.0]);
}

#[test]
fn the_commanded_motion_keeps_a_bounded_history() {
    let mut c = Commanded::new(law(), &[0], 1.0, 0, &[0.0], 0);
    for k in 1..=(2 * HISTORY as i64) {
        c.command(k * S, &[k as f64 * 1e-3]);
    }
    let mut p = [0.0];
    // One second apart: each small move is over and settled before the next.
    c.at(2 * HISTORY as i64 * S - S / 10, &mut p);
    assert!(
        (p[0] - (2.0 * HISTORY as f64 - 1.0) * 1e-3).abs() < 1e-12,
        "{p:?}"
    );
    c.at(0, &mut p);
    assert!(
        (p[0] - HISTORY as f64 * 1e-3).abs() < 1e-12,
        "older than the history: its oldest plan, {p:?}"
    );
}

#[test]
fn a_late_send_replans_the_newest_command_from_then() {
    let mut c = Commanded::new(law(), &[0], 1.0, 0, &[0.0], 0);
    c.command(S, &[1.0]);
    c.retime_last(S + S / 2);
    let mut p = [0.0];
    c.at(S + 2 * S / 5, &mut p);
    assert_eq!(p, [0.0], "not moving before the command left");
    c.at(10 * S, &mut p);
    assert_eq!(p, [1.0]);
    let model = law();
    let plan = model.retarget(
        &model.at_rest(&[0.0; AXES], 0.0),
        0.5,
        &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        1.0,
    );
    c.at(2 * S, &mut p);
    assert!(
        (p[0] - model.encoder(&plan, 1.0)[0]).abs() < 1e-12,
        "the law shifted to the send"
    );
}
