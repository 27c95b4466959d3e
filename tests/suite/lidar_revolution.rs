//! Revolution assembly (cut at the wrap or the protocol mark, partial first revolution
//! dropped, jitter and missing frames) and mounting (mirror, offset, session metadata).

// Helpers outside #[test] functions unwrap too, as tests do (clippy.toml allows it there).
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use railcal::device::lidar::delta2::{
    CheckKind, Delta2Decoder, Delta2Measurement, Delta2Message, Delta2Point, encode_frame,
};
use railcal::device::lidar::ldrobot::{self, LdDecoder, LdMeasurement, LdMessage, LdPoint};
use railcal::device::lidar::revolution::{
    MAX_SAMPLES_PER_REVOLUTION, Mounting, RevolutionAssembler, RevolutionStats,
};
use railcal::device::lidar::{Decoder, LidarSample, normalize_deg};
use railcal::model::{LidarInfo, Motion, RailToward, Scan, Session, Stop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn sample(angle_deg: f64, range_mm: f64) -> LidarSample {
    LidarSample {
        angle_deg,
        range_mm,
        intensity: 1.0,
    }
}

/// Pushes unmarked samples at these angles; returns the emitted scans.
fn assemble(angles: &[f64], mounting: Mounting) -> (Vec<Scan>, RevolutionStats, usize) {
    let mut a = RevolutionAssembler::new(mounting);
    let mut scans = Vec::new();
    for (i, &angle) in angles.iter().enumerate() {
        if let Some(s) = a.push(sample(angle, i as f64), false) {
            scans.push(s);
        }
    }
    (scans, a.stats(), a.in_progress_len())
}

/// `turns` turns of `per_turn` evenly spaced samples from `start_deg`, sweeping with `sign`.
fn sweep(start_deg: f64, sign: f64, per_turn: usize, turns: f64) -> Vec<f64> {
    let n = (per_turn as f64 * turns) as usize;
    (0..n)
        .map(|k| normalize_deg(start_deg + sign * 360.0 * k as f64 / per_turn as f64))
        .collect()
}

/// The device angles of a scan's samples are recovered through the sample's index (the
/// range carries it).
fn indices(scan: &Scan) -> Vec<usize> {
    scan.range_mm.iter().map(|&r| r as usize).collect()
}

#[test]
fn clockwise_device_cuts_at_zero_and_drops_the_partial_first_turn() {
    // A clockwise vendor converted to our convention: angles decrease. Start at 90°.
    let angles = sweep(90.0, -1.0, 400, 3.5);
    let (scans, stats, in_progress) = assemble(&angles, Mounting::default());
    // 90° → 0° is partial (100 samples); then 3 complete turns; then the last quarter turn.
    assert_eq!(scans.len(), 3);
    assert_eq!(stats.revolutions, 3);
    assert_eq!(stats.partial_samples_dropped, 100);
    for scan in &scans {
        assert_eq!(scan.angle_deg.len(), 400);
        assert_eq!(scan.angle_deg[0], 0.0);
        // Then 359.1, 358.2, ... in measurement order.
        assert!((scan.angle_deg[1] - (360.0 - 0.9)).abs() < 1e-9);
        assert_eq!(scan.intensity.as_ref().unwrap().len(), 400);
    }
    assert_eq!(indices(&scans[0])[0], 100);
    assert_eq!(in_progress, angles.len() - 100 - 1200);
}

#[test]
fn counter_clockwise_device_cuts_at_zero_too() {
    let angles = sweep(300.0, 1.0, 360, 2.5);
    let (scans, stats, _) = assemble(&angles, Mounting::default());
    assert_eq!(scans.len(), 2, "{stats:?}");
    assert_eq!(stats.partial_samples_dropped, 60);
    for scan in &scans {
        assert_eq!(scan.angle_deg.len(), 360);
        assert_eq!(scan.angle_deg[0], 0.0);
        assert_eq!(scan.angle_deg[359], 359.0);
    }
}

#[test]
fn a_partial_turn_alone_emits_nothing() {
    let angles = sweep(10.0, 1.0, 360, 0.9);
    let (scans, stats, in_progress) = assemble(&angles, Mounting::default());
    assert!(scans.is_empty());
    assert_eq!(stats.revolutions, 0);
    assert_eq!(
        in_progress + stats.partial_samples_dropped as usize,
        angles.len()
    );
}

#[test]
fn jitter_around_zero_cuts_once_per_turn() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    // 0.5° steps with ±0.6° of jitter: samples near 0° come out of order across the wrap.
    let angles: Vec<f64> = sweep(180.0, -1.0, 720, 5.5)
        .into_iter()
        .map(|a| normalize_deg(a + rng.random_range(-0.6..0.6)))
        .collect();
    let reversed_across_zero = angles
        .windows(2)
        .filter(|p| (p[0] < 1.0 && p[1] > 359.0) || (p[0] > 359.0 && p[1] < 1.0))
        .count();
    assert!(reversed_across_zero > 5, "{reversed_across_zero}");
    let (scans, stats, _) = assemble(&angles, Mounting::default());
    assert_eq!(scans.len(), 4, "{stats:?}");
    for scan in &scans {
        let n = scan.angle_deg.len();
        assert!((718..=722).contains(&n), "{n}");
    }
}

#[test]
fn missing_frames_leave_gaps_not_extra_revolutions() {
    // 16 frames of 22.5° per turn (Delta-2A), clockwise; drop some, including wrap frames.
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut angles = Vec::new();
    let mut kept_per_turn = [0usize; 8];
    for frame in 0..(16 * 8) {
        let turn = frame / 16;
        let start = (frame % 16) as f64 * 22.5;
        let dropped = rng.random_bool(0.25) || (frame % 16 == 0 && turn % 3 == 1);
        if dropped {
            continue;
        }
        kept_per_turn[turn] += 1;
        for k in 0..20 {
            angles.push(normalize_deg(-(start + 22.5 * k as f64 / 20.0)));
        }
    }
    let (scans, stats, _) = assemble(&angles, Mounting::default());
    // The stream starts at a turn boundary, so turn 0 counts as the partial first one.
    assert_eq!(scans.len(), 6, "{stats:?}");
    for (scan, kept) in scans.iter().zip(&kept_per_turn[1..]) {
        assert_eq!(scan.angle_deg.len(), kept * 20);
    }
}

#[test]
fn mounting_is_applied_before_storing() {
    let angles = sweep(90.0, -1.0, 400, 2.5);
    let mounting = Mounting {
        mirrored: true,
        angle_offset_deg: 30.0,
    };
    let (plain, _, _) = assemble(&angles, Mounting::default());
    let (mounted, _, _) = assemble(&angles, mounting);
    // The cut is on the device angle, so the same samples fall in each revolution.
    assert_eq!(plain.len(), mounted.len());
    for (p, m) in plain.iter().zip(&mounted) {
        assert_eq!(p.range_mm, m.range_mm);
        for (&a, &b) in p.angle_deg.iter().zip(&m.angle_deg) {
            let want = normalize_deg(-a + 30.0);
            assert!((b - want).abs() < 1e-9, "{a} → {b}, want {want}");
            assert!((0.0..360.0).contains(&b));
        }
    }
    // An upside-down clockwise unit comes out counter-clockwise: angles increase.
    let m = &mounted[0];
    assert!((m.angle_deg[1] - m.angle_deg[0] - 0.9).abs() < 1e-9);
}

#[test]
fn protocol_mark_starts_the_first_revolution() {
    let mut a = RevolutionAssembler::new(Mounting::default());
    let angles = sweep(0.0, -1.0, 100, 2.0);
    let mut scans = Vec::new();
    for (i, &angle) in angles.iter().enumerate() {
        scans.extend(a.push(sample(angle, i as f64), i % 100 == 0));
    }
    // Marked at the very first sample: the first turn is complete and kept.
    assert_eq!(scans.len(), 1);
    assert_eq!(scans[0].angle_deg.len(), 100);
    assert_eq!(a.stats().partial_samples_dropped, 0);
}

#[test]
fn mark_next_to_the_wrap_does_not_cut_twice() {
    // Marks one sample before the wrap (like a unit whose mark leads zero): one cut per turn.
    // 180° → 359° is partial; 4 turns from the mark at 359° end at the last sample.
    let angles = sweep(180.0, 1.0, 360, 4.5);
    let mut a = RevolutionAssembler::new(Mounting::default());
    let mut scans = Vec::new();
    for (i, &angle) in angles.iter().enumerate() {
        let mark = angle == 359.0;
        scans.extend(a.push(sample(angle, i as f64), mark));
    }
    assert_eq!(scans.len(), 4, "{:?}", a.stats());
    for s in &scans {
        assert_eq!(s.angle_deg.len(), 360);
        assert_eq!(s.angle_deg[0], 359.0);
    }
    // Marks one sample after the wrap: still one cut per turn, at the wrap; the fourth turn
    // is still open at the end.
    let mut a = RevolutionAssembler::new(Mounting::default());
    let mut scans = Vec::new();
    for (i, &angle) in angles.iter().enumerate() {
        scans.extend(a.push(sample(angle, i as f64), angle == 1.0));
    }
    assert_eq!(scans.len(), 3);
    assert!(scans.iter().all(|s| s.angle_deg.len() == 360));
    assert!(scans.iter().all(|s| s.angle_deg[0] == 0.0));
}

#[test]
fn non_finite_angles_are_dropped_and_counted() {
    let mut a = RevolutionAssembler::new(Mounting::default());
    assert!(a.push(sample(f64::NAN, 1.0), false).is_none());
    assert!(a.push(sample(f64::INFINITY, 1.0), true).is_none());
    assert_eq!(a.stats().invalid_samples_dropped, 2);
    assert_eq!(a.in_progress_len(), 0);
}

#[test]
fn a_stalled_stream_stays_bounded_and_recovers() {
    let mut a = RevolutionAssembler::new(Mounting::default());
    let mut scans = Vec::new();
    let mut i = 0usize;
    let mut push = |a: &mut RevolutionAssembler, angle: f64, scans: &mut Vec<Scan>| {
        scans.extend(a.push(sample(angle, i as f64), false));
        i += 1;
    };
    // Stalled from the start: the direction is never decided.
    for k in 0..(MAX_SAMPLES_PER_REVOLUTION + 1000) {
        push(&mut a, 10.0 + 0.01 * (k % 3) as f64, &mut scans);
        assert!(a.in_progress_len() <= MAX_SAMPLES_PER_REVOLUTION);
    }
    assert!(a.stats().overlong_samples_dropped >= MAX_SAMPLES_PER_REVOLUTION as u64);
    // Turning: revolutions come out.
    for angle in sweep(10.0, 1.0, 360, 3.0) {
        push(&mut a, angle, &mut scans);
    }
    assert_eq!(scans.len(), 2, "{:?}", a.stats());
    // Stalled mid-stream: the revolution in progress is dropped, memory stays bounded.
    let before = a.stats().overlong_samples_dropped;
    for k in 0..(MAX_SAMPLES_PER_REVOLUTION + 1000) {
        push(&mut a, 10.0 + 0.01 * (k % 3) as f64, &mut scans);
        assert!(a.in_progress_len() <= MAX_SAMPLES_PER_REVOLUTION);
    }
    assert!(a.stats().overlong_samples_dropped > before);
    assert_eq!(scans.len(), 2);
    // Turning again: the first cut only ends the partial turn, then revolutions resume.
    for angle in sweep(10.0, 1.0, 360, 3.0) {
        push(&mut a, angle, &mut scans);
    }
    assert_eq!(scans.len(), 4, "{:?}", a.stats());
    assert!(scans.iter().all(|s| s.angle_deg.len() == 360));
}

#[test]
fn mounting_round_trips_through_session_metadata() {
    let mounting = Mounting {
        mirrored: true,
        angle_offset_deg: -12.5,
    };
    let mut info = LidarInfo {
        model: Some("Delta-2A".into()),
        ..LidarInfo::default()
    };
    mounting.record(&mut info);
    assert_eq!(Mounting::from_info(&info), Some(mounting));
    assert_eq!(Mounting::from_info(&LidarInfo::default()), None);
    let session = Session {
        sphere_radius_mm: Some(100.0),
        rail_toward: RailToward::PlusZ,
        lidar: Some(info),
        rail: None,
        notes: None,
        captured_utc: None,
        motion: Motion::StopAndGo,
        rail_track: None,
        stops: vec![Stop {
            rail_mm: 0.0,
            scans: vec![Scan {
                angle_deg: vec![0.0],
                range_mm: vec![500.0],
                intensity: None,
                t_s: None,
            }],
        }],
    };
    let text = railcal::files::session_to_json(&session);
    assert!(
        text.contains(r#""mounting":{"angle_offset_deg":-12.5,"mirrored":true}"#),
        "{text}"
    );
    let back = railcal::files::parse_session(text.as_bytes(), "test").unwrap();
    assert_eq!(
        Mounting::from_info(back.session.lidar.as_ref().unwrap()),
        Some(mounting)
    );
}

#[test]
fn delta2_frames_assemble_into_revolutions() {
    // 3 turns of Delta-2A frames starting at frame 5; the start-angle-0 frames mark turns.
    let mut bytes = Vec::new();
    for f in 5..(16 * 3 + 3) {
        let m = Delta2Measurement {
            speed_x20_rps: 130,
            start_angle_cdeg: (f % 16) as u16 * 2250,
            points: vec![
                Delta2Point {
                    signal: 9,
                    distance_q2: 4000
                };
                30
            ],
            ..Delta2Measurement::default()
        };
        encode_frame(
            1,
            &Delta2Message::Measurement(m),
            CheckKind::Sum16,
            &mut bytes,
        )
        .unwrap();
    }
    let mut d = Delta2Decoder::new();
    let mut frames = Vec::new();
    d.feed(&bytes, &mut frames);
    let mut a = RevolutionAssembler::new(Mounting::default());
    let mut scans = Vec::new();
    for f in &frames {
        a.push_frame(f, &mut scans);
    }
    assert_eq!(scans.len(), 2);
    for s in &scans {
        assert_eq!(s.angle_deg.len(), 16 * 30);
        assert_eq!(s.angle_deg[0], 0.0);
        assert!(s.range_mm.iter().all(|&r| r == 1000.0));
    }
    assert_eq!(a.stats().partial_samples_dropped, 11 * 30);
}

#[test]
fn ldrobot_packets_assemble_into_revolutions() {
    // LD06 at 10 Hz: packets of 12 points, 0.8° apart, no revolution mark.
    let mut bytes = Vec::new();
    let span = 880u32;
    let mut start = 20000u32;
    for _ in 0..200 {
        let m = LdMeasurement {
            speed_deg_per_s: 3600,
            start_angle_cdeg: start as u16,
            end_angle_cdeg: ((start + span) % 36000) as u16,
            points: [LdPoint {
                distance_mm: 700,
                intensity: 100,
            }; ldrobot::POINTS],
            ..LdMeasurement::default()
        };
        ldrobot::encode_frame(&LdMessage::Measurement(m), &mut bytes);
        start = (start + span + 80) % 36000;
    }
    let mut d = LdDecoder::new();
    let mut frames = Vec::new();
    d.feed(&bytes, &mut frames);
    let mut a = RevolutionAssembler::new(Mounting::default());
    let mut scans = Vec::new();
    for f in &frames {
        a.push_frame(f, &mut scans);
    }
    // 200 × 9.6° = 1920° from 200°: cuts at 360°, 720°, ..., 1800° → 4 complete turns.
    assert_eq!(scans.len(), 4);
    for s in &scans {
        assert_eq!(s.angle_deg.len(), 450);
        let first = s.angle_deg[0];
        assert!(!(1.0..=359.0).contains(&first), "{first}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    /// Any start, direction, sampling and jitter: one revolution per full turn after the
    /// first cut, and every sample accounted for.
    #[test]
    fn one_revolution_per_turn(
        start in 0.0f64..360.0,
        clockwise in any::<bool>(),
        per_turn in 20usize..800,
        turns in 1.2f64..6.0,
        jitter_frac in 0.0f64..0.45,
        seed in any::<u64>(),
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let step = 360.0 / per_turn as f64;
        let sign = if clockwise { -1.0 } else { 1.0 };
        let angles: Vec<f64> = sweep(start, sign, per_turn, turns)
            .into_iter()
            .map(|a| normalize_deg(a + jitter_frac * step * rng.random_range(-1.0..1.0)))
            .collect();
        let (scans, stats, in_progress) = assemble(&angles, Mounting::default());
        // Number of times the ideal sweep passes 0°, minus the first cut (which only ends
        // the partial turn). Jitter may move a cut by a sample, which changes the count only
        // when the stream starts or ends right at 0°.
        let progress = |k: usize| sign * (start + sign * 360.0 * k as f64 / per_turn as f64);
        let first = progress(0);
        let last = progress(angles.len() - 1);
        let cuts = ((last / 360.0).floor() - (first / 360.0).floor()) as i64;
        let emitted = scans.len() as i64;
        let ends_near_zero = angles.first().is_some_and(|&a| near_zero(a, step))
            || angles.last().is_some_and(|&a| near_zero(a, step));
        let off_by = (emitted - (cuts - 1)).abs();
        prop_assert!(off_by == 0 || (off_by == 1 && ends_near_zero), "{} vs {}", emitted, cuts);
        let total: usize = scans.iter().map(|s| s.angle_deg.len()).sum::<usize>()
            + stats.partial_samples_dropped as usize
            + in_progress;
        prop_assert_eq!(total, angles.len());
        for s in &scans {
            prop_assert!((s.angle_deg.len() as i64 - per_turn as i64).abs() <= 1);
        }
    }
}

/// Whether a stream that starts or ends at this angle is within a sample step of 0° (a cut
/// there may fall either side).
fn near_zero(angle_deg: f64, step_deg: f64) -> bool {
    !(step_deg..360.0 - step_deg).contains(&angle_deg)
}
