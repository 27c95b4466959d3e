//! YDLIDAR `AA 55` protocol: the SDK document's zero packet, the T-mini Plus capture
//! (Ar-Ray-code/tmini_plus_emulator `data/example_data.txt`, protocols.md §5–6), both check
//! variants, the start-up descriptor and device info, resync after corruption, split
//! invariance, garbage and fuzzing, emulator round trips for X2, X4 and T-mini.
#![allow(clippy::unwrap_used)]

use std::collections::HashSet;

use proptest::prelude::*;
use railcal::device::lidar::revolution::{Mounting, RevolutionAssembler};
use railcal::device::lidar::ydlidar::{
    AngleCorrection, SampleWidth, YdDecoder, YdEmulator, YdFrame, YdMessage, YdModel, YdPacket,
    YdRawSample, angle_word, check_code, encode_packet, triangulation_correction_deg,
};
use railcal::device::lidar::{Decoder, DecoderStats, LidarSample, plausibility};
use railcal::model::Scan;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::lidar_ldrobot::corrupt;
use super::lidar_rplidar::{ang, nearest};

/// The zero packet of the YDLIDAR SDK's `doc/YDLidar-SDK-Communication-Protocol.md`.
const SDK_ZERO_PACKET: [u8; 12] = [
    0xAA, 0x55, 0x01, 0x01, 0x53, 0xAE, 0x53, 0xAE, 0xAB, 0x54, 0x00, 0x00,
];

/// The T-mini Plus capture, one packet per line (see the file's header).
fn tmini_capture() -> Vec<Vec<u8>> {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/ydlidar/tmini_plus_example_data.txt"
    ))
    .unwrap();
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            l.split_whitespace()
                .map(|h| u8::from_str_radix(h, 16).unwrap())
                .collect()
        })
        .collect()
}

fn decode_all(bytes: &[u8]) -> (Vec<YdFrame>, DecoderStats, usize) {
    decode_split(bytes, &[])
}

fn decode_split(bytes: &[u8], cuts: &[usize]) -> (Vec<YdFrame>, DecoderStats, usize) {
    let mut d = YdDecoder::new();
    let mut out = Vec::new();
    let mut at = 0;
    for &c in cuts {
        let c = c.clamp(at, bytes.len());
        d.feed(&bytes[at..c], &mut out);
        at = c;
    }
    d.feed(&bytes[at..], &mut out);
    // The input is a whole recording: decide what waits for bytes that will not come.
    d.finish(&mut out);
    (out, d.stats(), d.buffered_len())
}

fn packets(frames: &[YdFrame]) -> Vec<&YdPacket> {
    frames
        .iter()
        .filter_map(|f| match &f.message {
            YdMessage::Packet(p) => Some(p),
            _ => None,
        })
        .collect()
}

fn assemble(frames: &[YdFrame]) -> Vec<Scan> {
    let mut asm = RevolutionAssembler::new(Mounting::default());
    let mut scans = Vec::new();
    for f in frames {
        asm.push_frame(f, &mut scans);
    }
    scans
}

// ---------------------------------------------------------------- vendor bytes

#[test]
fn sdk_zero_packet_decodes_as_documented() {
    let (frames, stats, buffered) = decode_all(&SDK_ZERO_PACKET);
    assert_eq!((stats.frames_ok, stats.bytes_skipped, buffered), (1, 0, 0));
    let p = packets(&frames)[0];
    assert!(p.is_zero_packet());
    assert_eq!(p.samples.len(), 1);
    assert_eq!(p.fsa, 0xAE53);
    // (0xAE53 >> 1) / 64 = 348.640625° clockwise; the distance is 0 (no correction).
    assert_eq!(p.first_angle_deg(), 348.640625);
    assert_eq!(frames[0].samples[0].range_mm, 0.0);
    assert!((frames[0].samples[0].angle_deg - (360.0 - 348.640625)).abs() < 1e-12);
    assert_eq!(p.scan_frequency_hz(), None);
}

#[test]
fn sdk_document_examples_for_distance_intensity_and_correction() {
    // Plain sample E5 6F: 0x6FE5 / 4 = 7161.25 mm.
    let mut b = Vec::new();
    let plain = YdPacket {
        ct: 0,
        fsa: 0x6FE5,
        lsa: 0x79BD,
        width: SampleWidth::Plain,
        samples: vec![
            YdRawSample {
                distance_q2: 0x6FE5,
                intensity: 0,
            };
            40
        ],
    };
    encode_packet(&plain, &mut b);
    let (frames, _, _) = decode_all(&b);
    let p = packets(&frames)[0];
    assert_eq!(frames[0].samples[0].range_mm, 7161.25);
    // FSA 0x6FE5 → 223.78°, LSA 0x79BD → 243.47° (the document's rounding).
    assert!((p.first_angle_deg() - 223.78).abs() < 0.01);
    assert!((p.last_angle_deg() - 243.47).abs() < 0.01);
    // Intensity sample 1F E5 6F: intensity 287, distance 7161 mm.
    let word = u16::from_le_bytes([0xE5, 0x6F]);
    let sample = YdRawSample {
        distance_q2: word & 0xFFFC,
        intensity: (u16::from(0xE5u8 & 3) << 8) | 0x1F,
    };
    assert_eq!(sample.intensity, 287);
    let mut b = Vec::new();
    encode_packet(
        &YdPacket {
            width: SampleWidth::Intensity,
            samples: vec![sample; 3],
            ..plain
        },
        &mut b,
    );
    assert_eq!(&b[10..13], &[0x1F, 0xE5, 0x6F]);
    let (frames, _, _) = decode_all(&b);
    assert_eq!(frames[0].samples[0].range_mm, 7161.0);
    assert_eq!(frames[0].samples[0].intensity, 287.0);
    // The document's corrections: −6.7622° at 1 m, −7.8374° at 8 m.
    assert!((triangulation_correction_deg(1000.0) + 6.7622).abs() < 1e-4);
    assert!((triangulation_correction_deg(8000.0) + 7.8374).abs() < 1e-4);
}

#[test]
fn tmini_capture_decodes_every_packet() {
    let lines = tmini_capture();
    assert_eq!(lines.len(), 155);
    let stream: Vec<u8> = lines.concat();
    let (frames, stats, buffered) = decode_all(&stream);
    // 146 lines are one packet each; 9 carry a second one (a zero packet): 164 in all,
    // every byte inside one (protocols.md §6 counted the 146 single-packet lines).
    assert_eq!(stats.frames_ok, 164, "{stats:?}");
    assert_eq!(stats.checksum_failures, 0);
    assert_eq!(stats.bytes_skipped, 0);
    assert_eq!(buffered, 0);
    let ps = packets(&frames);
    assert!(ps.iter().all(|p| p.width == SampleWidth::Intensity));
    let zero: Vec<&&YdPacket> = ps.iter().filter(|p| p.is_zero_packet()).collect();
    assert_eq!(zero.len(), 9);
    // Zero packets report 5.8–6.3 Hz (CT 0x75, 0x7F), a T-mini Plus's 6 Hz.
    for z in &zero {
        let f = z.scan_frequency_hz().unwrap();
        assert!((5.0..7.0).contains(&f), "{f}");
    }
    // Ranges are a room's (T-mini Plus: 0.05–12 m), angles interpolate forward.
    let samples: Vec<&LidarSample> = frames.iter().flat_map(|f| &f.samples).collect();
    assert!(samples.iter().all(|s| s.range_mm < 12_000.0));
    let valid = samples.iter().filter(|s| s.range_mm > 0.0).count();
    assert!(
        valid > samples.len() * 3 / 4,
        "{valid} of {}",
        samples.len()
    );
    // The capture opens at 268° and jumps from 330° to 0.6° between lines 3 and 4 (packets
    // missing there, no zero packet): that wrap cuts too. So 9 revolutions: the wrap to the
    // first zero packet, then 8 between the 9 zero packets; about 4000 samples/s / 6 Hz each.
    let scans = assemble(&frames);
    assert_eq!(scans.len(), 9);
    for s in &scans {
        assert!(
            (600..720).contains(&s.range_mm.len()),
            "{}",
            s.range_mm.len()
        );
    }
    // The intensity variant is a T-mini: no triangulation correction by default, so the
    // first sample of a packet sits exactly at FSA.
    let first = &frames[0];
    let YdMessage::Packet(p) = &first.message else {
        panic!()
    };
    assert!((first.samples[0].angle_deg - (360.0 - p.first_angle_deg())).abs() < 1e-9);
}

#[test]
fn both_check_variants_and_switching_between_them() {
    let plain = YdPacket {
        ct: 0,
        fsa: angle_word(10.0),
        lsa: angle_word(20.0),
        width: SampleWidth::Plain,
        samples: (0..12)
            .map(|i| YdRawSample {
                distance_q2: 4000 + i,
                intensity: 0,
            })
            .collect(),
    };
    let intensity = YdPacket {
        width: SampleWidth::Intensity,
        samples: (0..12)
            .map(|i| YdRawSample {
                distance_q2: 4000 + 4 * i,
                intensity: 100 + i,
            })
            .collect(),
        ..plain.clone()
    };
    let mut b = Vec::new();
    for p in [&plain, &intensity, &plain] {
        encode_packet(p, &mut b);
    }
    let (frames, stats, _) = decode_all(&b);
    assert_eq!(stats.frames_ok, 3);
    assert_eq!(stats.checksum_failures, 0);
    let ps = packets(&frames);
    assert_eq!(*ps[0], plain);
    assert_eq!(*ps[1], intensity);
    assert_eq!(*ps[2], plain);
    // The variants' check codes differ for the same header: each packet passes only its own.
    let mut one = Vec::new();
    encode_packet(&intensity, &mut one);
    assert_ne!(
        check_code(&one, SampleWidth::Plain),
        check_code(&one, SampleWidth::Intensity)
    );
}

#[test]
fn plain_packets_get_the_triangulation_correction() {
    let mut b = Vec::new();
    let p = YdPacket {
        ct: 0,
        fsa: angle_word(100.0),
        lsa: angle_word(110.0),
        width: SampleWidth::Plain,
        samples: vec![
            YdRawSample {
                distance_q2: 4 * 1000,
                intensity: 0,
            };
            11
        ],
    };
    encode_packet(&p, &mut b);
    let (frames, _, _) = decode_all(&b);
    for (i, s) in frames[0].samples.iter().enumerate() {
        let vendor = 100.0 + i as f64 + triangulation_correction_deg(1000.0);
        assert!((s.angle_deg - (360.0 - vendor)).abs() < 1e-9, "{i}: {s:?}");
    }
    // Turned off, the raw angles come through.
    let mut d = YdDecoder::new().with_angle_correction(AngleCorrection::Never);
    let mut out = Vec::new();
    d.feed(&b, &mut out);
    d.finish(&mut out);
    assert!((out[0].samples[0].angle_deg - 260.0).abs() < 1e-9);
}

#[test]
fn start_up_descriptor_and_device_info_are_recognised() {
    let mut emu = YdEmulator::new(YdModel::X2);
    assert!(emu.is_scanning());
    let mut bytes = emu.take_output();
    assert_eq!(&bytes[..7], &[0xA5, 0x5A, 0x14, 0x00, 0x00, 0x00, 0x04]);
    assert_eq!(&bytes[27..34], &[0xA5, 0x5A, 0x05, 0x00, 0x00, 0x40, 0x81]);
    bytes.extend_from_slice(&SDK_ZERO_PACKET);
    let (frames, stats, _) = decode_all(&bytes);
    assert!(matches!(frames[0].message, YdMessage::Info(i) if i.model == 6));
    assert_eq!(frames[1].message, YdMessage::ScanStarted);
    assert!(matches!(frames[2].message, YdMessage::Packet(_)));
    assert_eq!(stats.bytes_skipped, 0);
    // Health answer while idle.
    let mut x4 = YdEmulator::new(YdModel::X4);
    assert!(x4.take_output().is_empty(), "the X4 is idle at power-on");
    x4.receive(&[0xA5, 0x92]);
    let (frames, _, _) = decode_all(&x4.take_output());
    assert_eq!(
        frames[0].message,
        YdMessage::Health {
            status: 0,
            error_code: 0
        }
    );
}

// ---------------------------------------------------------------- corruption, resync

#[test]
fn bad_check_code_is_counted_then_resynced() {
    let mut b = SDK_ZERO_PACKET.to_vec();
    b[6] ^= 0x10;
    b.extend_from_slice(&SDK_ZERO_PACKET);
    let (frames, stats, _) = decode_all(&b);
    assert_eq!(frames.len(), 1);
    assert_eq!(stats.checksum_failures, 1);
    assert_eq!(stats.bytes_skipped, 12);
}

#[test]
fn packet_starting_inside_a_truncated_one_is_found() {
    let lines = tmini_capture();
    let mut b = lines[0][..60].to_vec();
    b.extend_from_slice(&lines[1]);
    let (frames, stats, buffered) = decode_all(&b);
    assert_eq!(packets(&frames).len(), 1);
    assert_eq!(
        packets(&frames)[0].fsa,
        u16::from_le_bytes([lines[1][4], lines[1][5]])
    );
    assert_eq!(buffered, 0);
    assert_eq!(stats.bytes_skipped, 60);
}

#[test]
fn incomplete_packet_waits_and_lsn_zero_is_no_packet() {
    let lines = tmini_capture();
    let (frames, _, buffered) = decode_all(&lines[0][..100]);
    assert!(frames.is_empty());
    assert_eq!(buffered, 100);
    let (frames, stats, _) = decode_all(&[0xAA, 0x55, 0x00, 0x00, 1, 2, 3, 4, 5, 6]);
    assert!(frames.is_empty());
    assert_eq!(stats.bytes_skipped, 10);
}

#[test]
fn one_percent_corruption_keeps_untouched_packets() {
    let lines = tmini_capture();
    let mut stream = Vec::new();
    let mut spans = Vec::new();
    for l in &lines {
        spans.push(stream.len()..stream.len() + l.len());
        stream.extend_from_slice(l);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let hit = corrupt(&mut stream, 0.01, &mut rng);
    let untouched: Vec<&Vec<u8>> = lines
        .iter()
        .zip(&spans)
        .filter(|(_, s)| !(*s).clone().any(|i| hit.contains(&i)))
        .map(|(l, _)| l)
        .collect();
    assert!(untouched.len() > 40, "{}", untouched.len());
    let (frames, stats, _) = decode_all(&stream);
    let got: HashSet<u16> = packets(&frames).iter().map(|p| p.fsa).collect();
    let kept = untouched
        .iter()
        .filter(|l| got.contains(&u16::from_le_bytes([l[4], l[5]])))
        .count();
    assert!(
        kept * 100 >= untouched.len() * 99,
        "{kept} of {}",
        untouched.len()
    );
    assert!(stats.checksum_failures > 0);
}

// ---------------------------------------------------------------- emulator round trips

fn scene(n: usize) -> Vec<LidarSample> {
    (0..n)
        .map(|i| {
            let a = 360.0 * i as f64 / n as f64;
            LidarSample {
                angle_deg: a,
                range_mm: if i % 41 == 0 {
                    0.0
                } else {
                    900.0 + 400.0 * (2.0 * a.to_radians()).sin()
                },
                intensity: (i % 200) as f64,
            }
        })
        .collect()
}

/// Revolutions an emulated `model` streams for `revs` pushes of `scene`, assembled.
fn emulated(model: YdModel, revs: usize, scene: &[LidarSample]) -> (Vec<Scan>, DecoderStats) {
    let mut emu = YdEmulator::new(model);
    emu.receive(&[0xA5, 0x60]);
    let mut bytes = Vec::new();
    for _ in 0..revs {
        assert!(emu.push_revolution(scene));
        bytes.extend(emu.take_output());
    }
    let (frames, stats, _) = decode_all(&bytes);
    (assemble(&frames), stats)
}

#[test]
fn tmini_round_trip_is_exact_to_the_wire_resolution() {
    let want = scene(720);
    let (scans, stats) = emulated(YdModel::TMini, 4, &want);
    assert_eq!(stats.checksum_failures, 0);
    // The first zero packet cuts nothing (a partial revolution before it is empty).
    assert_eq!(scans.len(), 3);
    for s in &scans {
        assert_eq!(s.range_mm.len(), 720);
        for (a, r) in s.angle_deg.iter().zip(&s.range_mm) {
            let k = ((a / 0.5).round() as usize) % 720;
            assert!(ang(*a, want[k].angle_deg) <= 1.0 / 128.0 + 1e-9, "{a}");
            assert!(
                (r - want[k].range_mm.round()).abs() < 1e-9,
                "{r} vs {:?}",
                want[k]
            );
        }
    }
}

#[test]
fn x4_round_trip_with_the_correction() {
    let want = scene(720);
    let (scans, stats) = emulated(YdModel::X4, 3, &want);
    assert_eq!(stats.checksum_failures, 0);
    assert_eq!(scans.len(), 2);
    for s in &scans {
        assert!(s.range_mm.len().abs_diff(720) <= 1, "{}", s.range_mm.len());
        let mut compared = 0;
        for (a, r) in s.angle_deg.iter().zip(&s.range_mm) {
            if *r == 0.0 {
                continue;
            }
            let at = LidarSample {
                angle_deg: *a,
                range_mm: *r,
                intensity: 0.0,
            };
            let w = nearest(&want, &at);
            // Raw angles are not evenly spaced when the range varies inside a packet; the
            // correction's variation over a packet of 40 samples stays below 0.1° here.
            assert!(ang(*a, w.angle_deg) < 0.1, "{a} vs {w:?}");
            assert!((r - w.range_mm).abs() <= 0.125 + 1e-9, "{r} vs {w:?}");
            compared += 1;
        }
        assert!(compared > 650, "{compared}");
    }
}

#[test]
fn plausibility_tells_a_capture_from_noise() {
    let stream: Vec<u8> = tmini_capture().concat();
    assert!(plausibility(YdDecoder::new(), &stream) > 0.99);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let noise: Vec<u8> = (0..20_000).map(|_| rng.random()).collect();
    assert!(plausibility(YdDecoder::new(), &noise) < 0.05);
}

// ---------------------------------------------------------------- invariants, fuzzing

fn check_invariants(input: &[u8], frames: &[YdFrame], stats: DecoderStats, buffered: usize) {
    let framed: usize = frames
        .iter()
        .map(|f| match &f.message {
            YdMessage::Packet(p) => 10 + p.samples.len() * p.width.bytes(),
            YdMessage::ScanStarted => 7,
            YdMessage::Info(_) => 27,
            YdMessage::Health { .. } => 10,
        })
        .sum();
    assert_eq!(
        framed as u64 + stats.bytes_skipped + buffered as u64,
        input.len() as u64,
        "every byte accounted for"
    );
    for s in frames.iter().flat_map(|f| &f.samples) {
        assert!((0.0..360.0).contains(&s.angle_deg), "{s:?}");
        assert!(s.range_mm >= 0.0 && s.range_mm.is_finite());
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn random_splits_give_the_same_frames(seed in any::<u64>(), cuts in prop::collection::vec(0usize..20_000, 0..40)) {
        let mut stream: Vec<u8> = tmini_capture().concat();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        corrupt(&mut stream, 0.005, &mut rng);
        let mut cuts = cuts;
        cuts.sort_unstable();
        let whole = decode_all(&stream);
        let split = decode_split(&stream, &cuts);
        let bytewise = decode_split(&stream, &(0..stream.len()).collect::<Vec<_>>());
        prop_assert_eq!(&whole.0, &split.0);
        prop_assert_eq!(whole.1, split.1);
        prop_assert_eq!(&whole.0, &bytewise.0);
        prop_assert_eq!(whole.1, bytewise.1);
        check_invariants(&stream, &whole.0, whole.1, whole.2);
    }

    #[test]
    fn random_bytes_are_accounted_for(bytes in prop::collection::vec(any::<u8>(), 0..3000)) {
        let (frames, stats, buffered) = decode_all(&bytes);
        check_invariants(&bytes, &frames, stats, buffered);
        let mut emu = YdEmulator::new(YdModel::X4);
        emu.receive(&bytes);
    }
}

#[test]
fn fuzz_mutated_captures_never_panic() {
    let seeds: Vec<Vec<u8>> = vec![tmini_capture().concat(), SDK_ZERO_PACKET.to_vec(), {
        let mut e = YdEmulator::new(YdModel::X2);
        e.push_revolution(&scene(360));
        e.take_output()
    }];
    let mut rng = ChaCha8Rng::seed_from_u64(0x7D);
    for _ in 0..3000 {
        let seed = &seeds[rng.random_range(0..seeds.len())];
        let start = rng.random_range(0..seed.len());
        let end = rng.random_range(start..=seed.len().min(start + 800));
        let mut input = seed[start..end].to_vec();
        for _ in 0..rng.random_range(0..6) {
            if input.is_empty() {
                break;
            }
            let i = rng.random_range(0..input.len());
            match rng.random_range(0..3) {
                0 => input[i] = rng.random(),
                1 => input.insert(
                    i,
                    *[0xAA, 0x55, 0xA5, 0x5A]
                        .get(rng.random_range(0..4))
                        .unwrap(),
                ),
                _ => {
                    input.remove(i);
                }
            }
        }
        let (frames, stats, buffered) = decode_all(&input);
        check_invariants(&input, &frames, stats, buffered);
    }
}

#[test]
fn all_zero_intensity_packets_keep_their_variant() {
    // A covered T-mini: every sample 0. Both check codes pass on zeros; the header after
    // each packet tells the variant, and the revolutions still come through (all zero).
    let covered: Vec<LidarSample> = scene(720)
        .into_iter()
        .map(|s| LidarSample {
            range_mm: 0.0,
            intensity: 0.0,
            ..s
        })
        .collect();
    let mut emu = YdEmulator::new(YdModel::TMini);
    emu.receive(&[0xA5, 0x60]);
    let mut bytes = Vec::new();
    for _ in 0..3 {
        emu.push_revolution(&covered);
        bytes.extend(emu.take_output());
    }
    let (frames, stats, _) = decode_all(&bytes);
    assert_eq!(stats.bytes_skipped, 0, "{stats:?}");
    assert!(
        packets(&frames)
            .iter()
            .all(|p| p.width == SampleWidth::Intensity)
    );
    let scans = assemble(&frames);
    assert_eq!(scans.len(), 2);
    assert!(
        scans
            .iter()
            .all(|s| s.range_mm.len() == 720 && s.valid_count() == 0)
    );
}

/// Emulated streams of every model decode alike whole, byte by byte and at random splits
/// (the two-width detection must not depend on how far a read reaches).
#[test]
fn emulated_streams_decode_the_same_however_they_are_split() {
    for model in [YdModel::X2, YdModel::X4, YdModel::TMini] {
        let mut emu = YdEmulator::new(model);
        emu.receive(&[0xA5, 0x60]);
        let mut bytes = Vec::new();
        for _ in 0..3 {
            assert!(emu.push_revolution(&scene(720)));
            bytes.extend(emu.take_output());
        }
        let whole = decode_all(&bytes);
        let bytewise = decode_split(&bytes, &(0..bytes.len()).collect::<Vec<_>>());
        // (Compared without printing: a difference is hundreds of samples long.)
        assert!(whole.0 == bytewise.0, "{model:?}: byte by byte differs");
        assert_eq!(whole.1, bytewise.1, "{model:?}: byte by byte");
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let mut cuts: Vec<usize> = (0..rng.random_range(1..60))
                .map(|_| rng.random_range(0..bytes.len()))
                .collect();
            cuts.sort_unstable();
            let split = decode_split(&bytes, &cuts);
            assert!(whole.0 == split.0, "{model:?}: cuts {cuts:?} differ");
        }
        // And every revolution comes out whole, at the model's width.
        assert!(assemble(&whole.0).len() >= 2, "{model:?}");
    }
}
