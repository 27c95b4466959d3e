//! RPLIDAR's newer scan modes: ultra (0x84) and HQ (0x83) capsules against the SL-SDK's
//! maths (transcribed here literally, in the SDK's integer types, as an independent
//! reference), emulator round trips, corruption, garbage and split feeding; the mode table
//! (GET_LIDAR_CONF), the best-mode choice and the `Named` override; automatic motor control.
#![allow(clippy::unwrap_used)]
// The SDK's truncated π values are part of the reference maths.
#![allow(clippy::approx_constant)]

use proptest::prelude::*;
use railcal::device::lidar::LidarSample;
use railcal::device::lidar::rplidar::decoder::{
    DecodeError, HQ_CAPSULE_LEN, ULTRA_CAPSULE_LEN, hq_crc32, varbitscale_decode,
};
use railcal::device::lidar::rplidar::driver::pick_mode;
use railcal::device::lidar::rplidar::{
    Action, AnswerType, DeviceInfo, EmulatedScanMode, Event, ModeChoice, MotorControl, Request,
    RevolutionBuilder, RplidarDecoder, RplidarDriver, RplidarEmulator, ScanMode, ScanModeInfo,
    StartError,
};
use rand::SeedableRng;
use rand_chacha::ChaCha20Rng;

use super::lidar_rplidar::{
    Out, ang, corrupt, decode_all, decode_chunks, errors, measurements, nearest, room, run_driver,
};

// ------------------------------------------------------------ the SDK's maths, literally

/// `_varbitscale_decode` of SL-SDK `handler_capsules.cpp`, in its own terms.
fn sdk_varbitscale(scaled: u32) -> (u32, u32) {
    let scaled_base = [3328u32, 1792, 1280, 512, 0];
    let scaled_lvl = [4u32, 3, 2, 1, 0];
    let target_base = [1u32 << 14, 1 << 12, 1 << 11, 1 << 9, 0];
    for i in 0..5 {
        let remain = scaled as i32 - scaled_base[i] as i32;
        if remain >= 0 {
            return (
                target_base[i] + ((remain as u32) << scaled_lvl[i]),
                scaled_lvl[i],
            );
        }
    }
    (0, 0)
}

/// `_onScanNodeUltraCapsuleData` for the previous capsule (start word `prev_word`, cabins
/// `prev`) when the current one (`cur_word`, first cabin `cur_first`) arrives:
/// (angle_q6, dist_q2) per sample, in the SDK's `int` arithmetic.
fn sdk_ultra(prev_word: u16, prev: &[u32; 32], cur_word: u16, cur_first: u32) -> Vec<(i32, i32)> {
    let current_start_q8 = i32::from(cur_word & 0x7FFF) << 2;
    let prev_start_q8 = i32::from(prev_word & 0x7FFF) << 2;
    let mut diff_q8 = current_start_q8 - prev_start_q8;
    if prev_start_q8 > current_start_q8 {
        diff_q8 += 360 << 8;
    }
    let inc_q16 = (diff_q8 << 3) / 3;
    let mut cur_raw_q16 = prev_start_q8 << 8;
    let mut out = Vec::new();
    for pos in 0..32 {
        let combined = prev[pos];
        let dist_major = combined & 0xFFF;
        let mut predict1 = ((combined << 10) as i32) >> 22;
        let mut predict2 = (combined as i32) >> 22;
        let major2_raw = if pos == 31 {
            cur_first & 0xFFF
        } else {
            prev[pos + 1] & 0xFFF
        };
        let (dist_major, mut lvl1) = sdk_varbitscale(dist_major);
        let (dist_major2, lvl2) = sdk_varbitscale(major2_raw);
        let mut base1 = dist_major as i32;
        let base2 = dist_major2 as i32;
        if dist_major == 0 && dist_major2 != 0 {
            base1 = dist_major2 as i32;
            lvl1 = lvl2;
        }
        let mut d = [(dist_major as i32) << 2, 0, 0];
        if !(predict1 as u32 == 0xFFFF_FE00 || predict1 as u32 == 0x1FF) {
            predict1 <<= lvl1;
            d[1] = (predict1 + base1) << 2;
        }
        if !(predict2 as u32 == 0xFFFF_FE00 || predict2 as u32 == 0x1FF) {
            predict2 <<= lvl2;
            d[2] = (predict2 + base2) << 2;
        }
        for dist_q2 in d {
            let mut offset_q16 = (7.5 * 3.1415926535 * 65536.0 / 180.0) as i32;
            if dist_q2 >= 50 * 4 {
                let k1 = 98361;
                let k2 = k1 / dist_q2;
                offset_q16 = (8.0 * 3.1415926535 * 65536.0 / 180.0) as i32
                    - (k2 << 6)
                    - (k2 * k2 * k2) / 98304;
            }
            let mut angle_q6 =
                (cur_raw_q16 - (f64::from(offset_q16) * 180.0 / 3.14159265) as i32) >> 10;
            cur_raw_q16 += inc_q16;
            if angle_q6 < 0 {
                angle_q6 += 360 << 6;
            }
            if angle_q6 >= 360 << 6 {
                angle_q6 -= 360 << 6;
            }
            out.push((angle_q6, dist_q2));
        }
    }
    out
}

/// CRC-32 bit by bit (no table): the reference for [`hq_crc32`], zero padding as
/// `sl_crc.cpp` `cal`.
fn crc32_bitwise_padded(bytes: &[u8]) -> u32 {
    let mut data = bytes.to_vec();
    data.extend(std::iter::repeat_n(0u8, 4 - (bytes.len() & 3)));
    let mut crc = 0xFFFF_FFFFu32;
    for b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

// ------------------------------------------------------------ capsule builders

const ULTRA_DESCRIPTOR: [u8; 7] = [0xA5, 0x5A, 0x84, 0x00, 0x00, 0x40, 0x84];

/// An ultra capsule with these start word and cabins, checksum filled in.
fn ultra_capsule(start_word: u16, cabins: &[u32; 32]) -> [u8; ULTRA_CAPSULE_LEN] {
    let mut c = [0u8; ULTRA_CAPSULE_LEN];
    c[2..4].copy_from_slice(&start_word.to_le_bytes());
    for (i, w) in cabins.iter().enumerate() {
        c[4 + 4 * i..8 + 4 * i].copy_from_slice(&w.to_le_bytes());
    }
    let x = c[2..].iter().fold(0u8, |a, b| a ^ b);
    c[0] = 0xA0 | (x & 0x0F);
    c[1] = 0x50 | (x >> 4);
    c
}

/// A cabin word from its fields: major (12 bits), predictions (10-bit two's complement).
fn cabin(major: u32, predict1: i32, predict2: i32) -> u32 {
    (major & 0xFFF) | (((predict1 as u32) & 0x3FF) << 12) | (((predict2 as u32) & 0x3FF) << 22)
}

/// Cabins covering the interesting cases: every scale level, negative and positive
/// predictions, the two void codes, a zero major borrowing the next one's base.
fn known_cabins(seed: u32) -> [u32; 32] {
    let mut c = [0u32; 32];
    let majors = [
        300, 511, 512, 900, 1279, 1280, 1500, 1791, 1792, 2500, 3327, 3328, 4000,
    ];
    for (i, w) in c.iter_mut().enumerate() {
        let k = i + seed as usize;
        let major = majors[k % majors.len()];
        let p1 = (k as i32 * 37) % 300 - 150;
        let p2 = (k as i32 * 53) % 200 - 40;
        *w = cabin(major, p1, p2);
    }
    c[3] = cabin(0, 5, -3); // zero major, next major non-zero
    c[7] = cabin(800, -512, 511); // both void
    c[8] = cabin(800, 511, -512);
    c
}

fn ultra_stream(words: &[(u16, [u32; 32])]) -> Vec<u8> {
    let mut b = ULTRA_DESCRIPTOR.to_vec();
    for (w, cabins) in words {
        b.extend_from_slice(&ultra_capsule(*w, cabins));
    }
    b
}

// ------------------------------------------------------------ ultra

#[test]
fn varbitscale_matches_the_sdk_for_every_code() {
    for code in 0..4096u32 {
        assert_eq!(varbitscale_decode(code), sdk_varbitscale(code), "{code}");
    }
}

#[test]
fn ultra_capsules_decode_to_the_sdk_maths() {
    // Three capsules at 10°, 12.5°, 15° (q6 640, 800, 960): the first two decode.
    let caps = [
        (640u16, known_cabins(0)),
        (800u16, known_cabins(5)),
        (960u16, known_cabins(9)),
    ];
    let (out, d) = decode_all(&ultra_stream(&caps));
    assert!(errors(&out).is_empty(), "{:?}", errors(&out));
    let m = measurements(&out);
    assert_eq!(m.len(), 2 * 96);
    let mut want = sdk_ultra(caps[0].0, &caps[0].1, caps[1].0, caps[1].1[0]);
    want.extend(sdk_ultra(caps[1].0, &caps[1].1, caps[2].0, caps[2].1[0]));
    let mut compared_nonzero = 0;
    for (got, (angle_q6, dist_q2)) in m.iter().zip(&want) {
        assert_eq!(i32::from(got.angle_q6), *angle_q6, "{got:?}");
        // Negative predictions past the base (which the SDK would wrap) do not occur here.
        assert!(*dist_q2 >= 0);
        assert_eq!(got.distance_q2 as i32, *dist_q2, "{got:?}");
        assert_eq!(got.quality, if *dist_q2 > 0 { 47 } else { 0 });
        compared_nonzero += usize::from(*dist_q2 > 0);
    }
    assert!(compared_nonzero > 150, "{compared_nonzero}");
    // The void predictions decode to 0, the zero major's neighbours to the borrowed base.
    assert_eq!(m[7 * 3 + 1].distance_q2, 0);
    assert_eq!(m[7 * 3 + 2].distance_q2, 0);
    assert_eq!(m[3 * 3].distance_q2, 0);
    assert!(m[3 * 3 + 1].distance_q2 > 0);
    assert_eq!(d.stats().common.frames_ok, 1 + 3);
}

#[test]
fn ultra_angle_offset_spans_the_sdk_range() {
    use railcal::device::lidar::rplidar::decoder::ultra_angle_offset_q16;
    // Below 50 mm: the 7.5° constant; far away the offset tends to 8°.
    let near = ultra_angle_offset_q16(100) as f64 / 65536.0;
    let far = ultra_angle_offset_q16(4 * 20_000) as f64 / 65536.0;
    assert!((near - 7.5).abs() < 1e-3, "{near}");
    assert!(far > 7.9 && far < 8.0, "{far}");
    let at_1m = ultra_angle_offset_q16(4000) as f64 / 65536.0;
    assert!(at_1m > 6.0 && at_1m < far, "{at_1m}");
}

#[test]
fn ultra_corrupted_capsule_costs_itself_and_its_neighbour() {
    let caps: Vec<(u16, [u32; 32])> = (0..6)
        .map(|i| (640 + 160 * i as u16, known_cabins(i)))
        .collect();
    let mut bytes = ultra_stream(&caps);
    // Flip a byte inside capsule 3's cabins.
    bytes[7 + 3 * ULTRA_CAPSULE_LEN + 50] ^= 0x40;
    let (out, d) = decode_all(&bytes);
    let errs = errors(&out);
    assert!(
        errs.iter()
            .any(|e| matches!(e, DecodeError::CapsuleChecksum { .. })),
        "{errs:?}"
    );
    assert_eq!(d.stats().common.checksum_failures, 1);
    // Capsules 0, 1 decode (2 waits for 3, which is lost; 2 is then decoded with the last
    // good span when 4 arrives), 4 decodes when 5 arrives: 4 of the 5 decodable capsules.
    let m = measurements(&out);
    assert_eq!(m.len(), 4 * 96, "{}", m.len());
}

#[test]
fn ultra_round_trip_through_the_emulator() {
    // Ranges constant per capsule (96 samples in the device's clockwise order), all with
    // the same SDK angle offset (k₂ = 98361 / d_q2 = 16 for 1447–1536 mm): the emulator's
    // base angles are then exact, and so are the ranges (even mm, the 2 mm scale step).
    let n = 960;
    let rev = |_phase: f64| -> Vec<LidarSample> {
        (0..n)
            .map(|i| LidarSample {
                angle_deg: 360.0 * i as f64 / n as f64,
                range_mm: 1450.0 + 8.0 * ((((n - i) % n) / 96) % 10) as f64,
                intensity: 0.0,
            })
            .collect()
    };
    let mut emu = RplidarEmulator::new();
    emu.receive(
        &Request::ExpressScan {
            working_mode: 2,
            flags: 0,
            param: 0,
        }
        .to_bytes(),
    );
    // The same scene every turn: a cut (where base angles wrap, the offset early) then
    // never mixes two scenes.
    for _ in 0..5 {
        assert!(emu.push_revolution(&rev(0.0)));
    }
    let bytes = emu.take_output();
    assert_eq!(&bytes[..7], &ULTRA_DESCRIPTOR);
    let (out, d) = decode_all(&bytes);
    assert!(errors(&out).is_empty(), "{:?}", errors(&out));
    let mut b = RevolutionBuilder::default();
    let full: Vec<Vec<LidarSample>> = measurements(&out)
        .iter()
        .filter_map(|x| b.push(x))
        .collect();
    // Revolution 0's first base angle lies past 0° by the offset: the first cut is near
    // the end of revolution 0, and one capsule of revolution 4 waits for the next.
    assert_eq!(full.len(), 3);
    let want = rev(0.0);
    for got in &full {
        assert!(got.len().abs_diff(n) <= 2, "{}", got.len());
        for s in got {
            let w = nearest(&want, s);
            // q6 angles, and the offset's q16 → q6 truncations: within 2/64°.
            assert!(
                ang(w.angle_deg, s.angle_deg) <= 2.0 / 64.0,
                "{w:?} vs {s:?}"
            );
            assert_eq!(w.range_mm, s.range_mm, "{w:?} vs {s:?}");
        }
    }
    assert_eq!(d.stats().capsule_samples_dropped, 0);
}

// ------------------------------------------------------------ HQ

/// An HQ capsule of these nodes (angle_z_q14, dist_mm_q2, quality, flag), CRC filled in.
fn hq_capsule(nodes: &[(u16, u32, u8, u8)]) -> Vec<u8> {
    let mut c = vec![0xA5];
    c.extend_from_slice(&0x0102_0304_0506_0708u64.to_le_bytes());
    for &(a, d, q, f) in nodes {
        c.extend_from_slice(&a.to_le_bytes());
        c.extend_from_slice(&d.to_le_bytes());
        c.push(q);
        c.push(f);
    }
    let crc = crc32_bitwise_padded(&c);
    c.extend_from_slice(&crc.to_le_bytes());
    c
}

fn known_hq_nodes(first: u16) -> Vec<(u16, u32, u8, u8)> {
    (0..96u16)
        .map(|i| {
            let a = first.wrapping_add(i * 171);
            let d = if i % 17 == 0 {
                0
            } else {
                4 * 1000 + u32::from(i) * 37
            };
            (a, d, (i * 5) as u8, u8::from(i == 0 && first == 0))
        })
        .collect()
}

const HQ_DESCRIPTOR: [u8; 7] = [0xA5, 0x5A, 0x0D, 0x03, 0x00, 0x40, 0x83];

#[test]
fn hq_crc_is_the_sdk_crc32() {
    let c = hq_capsule(&known_hq_nodes(0));
    assert_eq!(c.len(), HQ_CAPSULE_LEN);
    let body = &c[..HQ_CAPSULE_LEN - 4];
    assert_eq!(hq_crc32(body), crc32_bitwise_padded(body));
    for len in 0..40 {
        let data: Vec<u8> = (0..len as u8).map(|x| x.wrapping_mul(29)).collect();
        assert_eq!(hq_crc32(&data), crc32_bitwise_padded(&data), "{len}");
    }
}

#[test]
fn hq_capsules_decode_node_by_node() {
    let nodes = known_hq_nodes(0);
    let mut bytes = HQ_DESCRIPTOR.to_vec();
    bytes.extend(hq_capsule(&nodes));
    let (out, d) = decode_all(&bytes);
    assert!(errors(&out).is_empty(), "{:?}", errors(&out));
    let Ok(Event::Descriptor(desc)) = out[0] else {
        panic!()
    };
    assert_eq!(desc.answer, AnswerType::Hq);
    let m = measurements(&out);
    assert_eq!(m.len(), 96);
    for (got, &(a, dist, q, f)) in m.iter().zip(&nodes) {
        // The SDK's q14 → q6: (q14 · 90) >> 8.
        assert_eq!(u32::from(got.angle_q6), (u32::from(a) * 90) >> 8);
        assert_eq!(got.distance_q2, dist);
        assert_eq!(got.quality, q >> 2);
        assert_eq!(got.new_revolution, f & 1 == 1);
    }
    assert!(m[0].new_revolution);
    assert_eq!(d.stats().common.frames_ok, 2);
}

#[test]
fn hq_bad_crc_is_counted_and_the_next_capsule_found() {
    let mut bytes = HQ_DESCRIPTOR.to_vec();
    let mut bad = hq_capsule(&known_hq_nodes(100));
    bad[300] ^= 0x01;
    bytes.extend(&bad);
    bytes.extend([0x11, 0xA5, 0x22]); // garbage with a false sync byte
    bytes.extend(hq_capsule(&known_hq_nodes(200)));
    let (out, d) = decode_all(&bytes);
    let errs = errors(&out);
    assert!(
        matches!(errs.first(), Some(DecodeError::HqCrc { .. })),
        "{errs:?}"
    );
    assert_eq!(measurements(&out).len(), 96);
    assert!(d.stats().common.checksum_failures >= 1);
}

#[test]
fn hq_round_trip_through_the_emulator() {
    let emu = RplidarEmulator::new().with_scan_modes(
        vec![
            EmulatedScanMode::new("Standard", AnswerType::Measurement, 500),
            EmulatedScanMode::new("HQ", AnswerType::Hq, 125),
        ],
        1,
    );
    let n = 960;
    let out = stream_mode(emu, 1, n, 3);
    let (decoded, _) = decode_all(&out);
    assert!(errors(&decoded).is_empty(), "{:?}", errors(&decoded));
    let mut b = RevolutionBuilder::default();
    let full: Vec<Vec<LidarSample>> = measurements(&decoded)
        .iter()
        .filter_map(|x| b.push(x))
        .collect();
    assert_eq!(full.len(), 2);
    for (r, got) in full.iter().enumerate() {
        let want = room(n, r as f64 * 0.1);
        assert_eq!(got.len(), n);
        for (s, w) in got.iter().zip(sorted_vendor(&want)) {
            assert!(
                ang(w.angle_deg, s.angle_deg) <= 1.0 / 64.0,
                "{w:?} vs {s:?}"
            );
            assert!(
                (w.range_mm - s.range_mm).abs() <= 0.125 + 1e-9,
                "{w:?} vs {s:?}"
            );
        }
    }
}

/// `samples` in the order the device sends them (vendor clockwise angle ascending).
fn sorted_vendor(samples: &[LidarSample]) -> Vec<LidarSample> {
    let mut v = samples.to_vec();
    v.sort_by(|a, b| {
        let va = (360.0 - a.angle_deg).rem_euclid(360.0);
        let vb = (360.0 - b.angle_deg).rem_euclid(360.0);
        va.total_cmp(&vb)
    });
    v
}

/// Bytes an emulator streams in working mode `mode` for `revs` room revolutions of `n`.
fn stream_mode(mut emu: RplidarEmulator, mode: u8, n: usize, revs: usize) -> Vec<u8> {
    emu.receive(
        &Request::ExpressScan {
            working_mode: mode,
            flags: 0,
            param: 0,
        }
        .to_bytes(),
    );
    for r in 0..revs {
        assert!(emu.push_revolution(&room(n, r as f64 * 0.1)));
    }
    emu.take_output()
}

fn hq_emulator() -> RplidarEmulator {
    RplidarEmulator::new().with_scan_modes(
        vec![
            EmulatedScanMode::new("Standard", AnswerType::Measurement, 500),
            EmulatedScanMode::new("Express", AnswerType::Capsuled, 250),
            EmulatedScanMode::new("Boost", AnswerType::UltraCapsuled, 125),
            EmulatedScanMode::new("HQ", AnswerType::Hq, 125),
        ],
        2,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn ultra_and_hq_split_feeding_gives_identical_output(
        cuts in prop::collection::vec(0usize..8000, 0..30).prop_map(|mut v| { v.sort_unstable(); v }),
        seed in any::<u64>(),
    ) {
        let ultra = stream_mode(hq_emulator(), 2, 500, 2);
        let hq = stream_mode(hq_emulator(), 3, 500, 2);
        let mut rng = ChaCha20Rng::seed_from_u64(seed);
        let (noisy_ultra, _) = corrupt(&ultra, 0.005, &mut rng);
        let (noisy_hq, _) = corrupt(&hq, 0.0005, &mut rng);
        for stream in [ultra, hq, noisy_ultra, noisy_hq] {
            let (whole, dw) = decode_all(&stream);
            let (pieces, dp) = decode_chunks(&stream, &cuts);
            let mut one = RplidarDecoder::new();
            let mut bytewise: Out = Vec::new();
            for b in &stream {
                one.decode(std::slice::from_ref(b), &mut bytewise);
            }
            prop_assert_eq!(&whole, &pieces);
            prop_assert_eq!(&whole, &bytewise);
            prop_assert_eq!(dw.stats(), dp.stats());
            prop_assert_eq!(dw.stats(), one.stats());
        }
    }

    #[test]
    fn garbage_after_an_ultra_or_hq_descriptor_never_panics(
        bytes in prop::collection::vec(any::<u8>(), 0..3000),
        hq in any::<bool>(),
    ) {
        let mut stream = if hq { HQ_DESCRIPTOR.to_vec() } else { ULTRA_DESCRIPTOR.to_vec() };
        stream.extend_from_slice(&bytes);
        let (out, d) = decode_all(&stream);
        for m in measurements(&out) {
            prop_assert!(m.angle_q6 < 23040);
            prop_assert!((0.0..360.0).contains(&m.to_sample().angle_deg));
        }
        prop_assert!(d.stats().common.bytes_skipped <= stream.len() as u64);
    }
}

// ------------------------------------------------------------ modes and the driver

fn info(model: u8, major: u8, minor: u8) -> DeviceInfo {
    DeviceInfo {
        model,
        firmware_minor: minor,
        firmware_major: major,
        hardware: 7,
        serial: [0; 16],
    }
}

fn conf_requests(emu: &RplidarEmulator) -> usize {
    emu.received()
        .iter()
        .filter(|r| matches!(r, Request::GetLidarConf { .. }))
        .count()
}

#[test]
fn best_mode_reads_the_table_and_starts_the_typical_mode() {
    let mut emu = hq_emulator();
    let mut drv = RplidarDriver::new(ModeChoice::Best, MotorControl::None);
    let (_, out) = run_driver(&mut drv, &mut emu, false, 200);
    assert!(drv.is_streaming(), "{:?}", drv.stats());
    let names: Vec<&str> = drv.scan_modes().iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["Standard", "Express", "Boost", "HQ"]);
    assert_eq!(drv.scan_modes()[2].answer_code, 0x84);
    assert_eq!(drv.scan_modes()[3].us_per_sample, 125.0);
    assert_eq!(drv.typical_mode(), Some(2));
    assert_eq!(drv.stream(), Some(AnswerType::UltraCapsuled));
    assert_eq!(drv.scan_mode_name(), "Boost");
    // Count, then 3 entries per mode, then the typical mode.
    assert_eq!(conf_requests(&emu), 1 + 3 * 4 + 1);
    assert!(emu.received().contains(&Request::ExpressScan {
        working_mode: 2,
        flags: 0,
        param: 0
    }));
    assert!(out.len() >= 720, "{} {:?}", out.len(), drv.stats());
}

#[test]
fn named_mode_overrides_the_choice_by_name_or_id() {
    for (asked, stream) in [
        ("hq", AnswerType::Hq),
        ("Express", AnswerType::Capsuled),
        ("0", AnswerType::Measurement),
    ] {
        let mut emu = hq_emulator();
        let mut drv = RplidarDriver::new(ModeChoice::Named(asked.into()), MotorControl::None);
        run_driver(&mut drv, &mut emu, false, 200);
        assert!(drv.is_streaming(), "{asked}");
        assert_eq!(drv.stream(), Some(stream), "{asked}");
    }
}

#[test]
fn an_unknown_mode_fails_listing_the_offered_ones() {
    let mut emu = hq_emulator();
    let mut drv = RplidarDriver::new(ModeChoice::Named("turbo".into()), MotorControl::Dtr);
    let (actions, _) = run_driver(&mut drv, &mut emu, false, 200);
    let Some(Action::Failed(e)) = actions.last() else {
        panic!("{actions:?}")
    };
    let msg = e.to_string();
    assert!(
        msg.contains("turbo") && msg.contains("2 Boost (0x84)") && msg.contains("3 HQ"),
        "{msg}"
    );
    assert!(
        !actions.contains(&Action::SetDtr { asserted: false }),
        "motor stays off"
    );
}

#[test]
fn old_firmware_has_no_table_and_best_is_legacy_express() {
    let mut emu = RplidarEmulator::new().without_lidar_conf();
    let mut drv = RplidarDriver::new(ModeChoice::Best, MotorControl::None);
    run_driver(&mut drv, &mut emu, false, 200);
    assert_eq!(conf_requests(&emu), 0);
    assert!(drv.scan_modes().is_empty());
    assert_eq!(drv.stream(), Some(AnswerType::Capsuled));
    assert_eq!(drv.scan_mode(), ScanMode::Express { working_mode: 0 });
}

#[test]
fn best_falls_back_to_standard_when_the_scan_goes_unanswered() {
    // A device that answers health and info (old firmware) but never an express scan.
    let mut drv = RplidarDriver::new(ModeChoice::Best, MotorControl::None);
    let health = [0xA5, 0x5A, 0x03, 0x00, 0x00, 0x00, 0x06, 0x00, 0x00, 0x00];
    let mut info_answer = vec![0xA5, 0x5A, 0x14, 0x00, 0x00, 0x00, 0x04];
    info_answer.extend_from_slice(&info(0x18, 1, 15).encode());
    let mut sent = Vec::new();
    let mut out = Vec::new();
    for _ in 0..100 {
        match drv.next_action() {
            Action::Send(b) => sent.push(b),
            Action::Receive { .. } => match sent.last().map(|b| b[1]) {
                Some(0x52) => drv.on_bytes(&health, &mut out),
                Some(0x50) => drv.on_bytes(&info_answer, &mut out),
                Some(0x20) => drv.on_bytes(&[0xA5, 0x5A, 0x05, 0x00, 0x00, 0x40, 0x81], &mut out),
                _ => drv.on_timeout(),
            },
            Action::Stream | Action::Failed(_) | Action::Stopped => break,
            _ => {}
        }
    }
    assert!(drv.is_streaming());
    assert!(drv.fell_back_to_standard());
    let express = Request::ExpressScan {
        working_mode: 0,
        flags: 0,
        param: 0,
    }
    .to_bytes();
    assert_eq!(sent.iter().filter(|b| **b == express).count(), 3);
    assert_eq!(sent.last(), Some(&vec![0xA5, 0x20]));
}

#[test]
fn pick_mode_prefers_typical_then_fastest_decoded() {
    let mode = |id, answer_code, us| ScanModeInfo {
        id,
        name: format!("m{id}"),
        answer_code,
        us_per_sample: us,
    };
    let modes = [
        mode(0, 0x81, 500.0),
        mode(1, 0x86, 30.0),
        mode(2, 0x85, 60.0),
        mode(3, 0x82, 120.0),
    ];
    // Typical is ultra-dense (not decoded): the fastest decoded one (dense) instead.
    assert_eq!(
        pick_mode(&ModeChoice::Best, &modes, Some(1)).unwrap(),
        ScanMode::Express { working_mode: 2 }
    );
    assert_eq!(
        pick_mode(&ModeChoice::Best, &modes, Some(3)).unwrap(),
        ScanMode::Express { working_mode: 3 }
    );
    assert_eq!(
        pick_mode(&ModeChoice::Best, &modes, Some(0)).unwrap(),
        ScanMode::Standard
    );
    let e = pick_mode(&ModeChoice::Named("m1".into()), &modes, None).unwrap_err();
    assert!(matches!(e, StartError::UnknownMode { .. }));
    assert!(e.to_string().contains("not decoded"), "{e}");
    assert_eq!(
        pick_mode(&ModeChoice::Named("standard".into()), &[], None).unwrap(),
        ScanMode::Standard
    );
}

#[test]
fn auto_motor_follows_the_model_series() {
    // A2 with a PWM accessory board: SET_MOTOR_PWM 660.
    let mut emu = RplidarEmulator::new().with_acc_board_flags(1);
    let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::Auto);
    run_driver(&mut drv, &mut emu, false, 100);
    assert_eq!(drv.motor(), MotorControl::Pwm(660));
    assert_eq!(emu.motor_pwm(), Some(660));
    // A2 without one: DTR.
    let mut emu = RplidarEmulator::new();
    let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::Auto);
    let (actions, _) = run_driver(&mut drv, &mut emu, false, 100);
    assert_eq!(drv.motor(), MotorControl::Dtr);
    assert!(actions.contains(&Action::SetDtr { asserted: false }));
    // S1 (series 6): the rpm command, no board query.
    let mut emu = RplidarEmulator::new().with_info(info(0x61, 1, 29));
    let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::Auto);
    run_driver(&mut drv, &mut emu, false, 100);
    assert_eq!(drv.motor(), MotorControl::Rpm(600));
    assert_eq!(emu.motor_rpm(), Some(600));
    assert!(
        !emu.received()
            .iter()
            .any(|r| matches!(r, Request::GetAccBoardFlag { .. }))
    );
    // A1 (series 1): DTR.
    let mut emu = RplidarEmulator::new().with_info(info(0x18, 1, 29));
    let mut drv = RplidarDriver::new(ScanMode::Standard, MotorControl::Auto);
    run_driver(&mut drv, &mut emu, false, 100);
    assert_eq!(drv.motor(), MotorControl::Dtr);
}
