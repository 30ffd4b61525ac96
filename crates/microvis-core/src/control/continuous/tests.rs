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

#[test]
fn trajectory_models_a_synchronised_straight_move() {
    // Two DOFs at 1 mm/s and 2 mm/s: a (1, 1) move takes 1 s, both arriving together.
    let mut t = Trajectory::new(2, &[1.0, 2.0], 0, &[0.0, 0.0], 0);
    t.command(1_000_000_000, &[1.0, 1.0]);
    let mut p = [0.0; 2];
    t.at(500_000_000, &mut p);
    assert_eq!(p, [0.0, 0.0], "at rest before the command");
    t.at(1_500_000_000, &mut p);
    assert_eq!(p, [0.5, 0.5]);
    // Re-planned from where it is at the new command.
    t.command(1_500_000_000, &[0.5, 0.0]);
    t.at(1_500_000_000, &mut p);
    assert_eq!(p, [0.5, 0.5]);
    t.at(1_625_000_000, &mut p);
    assert_eq!(p, [0.5, 0.25], "0.5 mm on DOF 2 at 2 mm/s takes 0.25 s");
    t.at(1_750_000_000, &mut p);
    assert_eq!(p, [0.5, 0.0]);
    t.at(9_000_000_000, &mut p);
    assert_eq!(p, [0.5, 0.0]);
}

#[test]
fn trajectory_keeps_a_bounded_history() {
    let mut t = Trajectory::new(1, &[f64::INFINITY], 1_000, &[0.0], 0);
    for k in 1..=(2 * HISTORY as i64) {
        t.command(k * 10_000, &[k as f64]);
    }
    let mut p = [0.0];
    // Instantaneous moves: the pose is the target commanded last before t (plus the delay).
    t.at(2 * HISTORY as i64 * 10_000 - 5_000, &mut p);
    assert_eq!(p, [2.0 * HISTORY as f64 - 1.0]);
    t.at(0, &mut p);
    assert_eq!(
        p,
        [HISTORY as f64],
        "older than the history: its oldest segment"
    );
}

#[test]
fn a_late_send_replans_the_newest_command_from_then() {
    let mut t = Trajectory::new(1, &[1.0], 0, &[0.0], 0);
    t.command(1_000_000_000, &[1.0]);
    t.retime_last(1_500_000_000);
    let mut p = [0.0];
    t.at(1_400_000_000, &mut p);
    assert_eq!(p, [0.0], "not moving before the command left");
    t.at(2_000_000_000, &mut p);
    assert_eq!(p, [0.5]);
}
