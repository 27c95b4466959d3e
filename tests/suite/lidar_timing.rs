//! Return timing against synthetic ground truth: the device-clock mapper (drift, bursty
//! receipts, the 30000 ms wrap, resets and gaps), receipt timing of a byte stream split at
//! random chunk points, and the invariants (one time per return, non-decreasing, no panic
//! on any bytes). Run with `--nocapture` to see the accuracy figures.

// Helpers outside #[test] functions unwrap too, as tests do (clippy.toml allows it there).
#![allow(clippy::unwrap_used)]

use crate::common::pty;

use proptest::prelude::*;
use railcal::device::lidar::delta2::Delta2Decoder;
use railcal::device::lidar::ldrobot::{
    self, LdDecoder, LdFrame, LdMeasurement, LdMessage, LdPoint, TIMESTAMP_WRAP_MS,
};
use railcal::device::lidar::revolution::{Mounting, RevolutionAssembler};
use railcal::device::lidar::timing::{
    DeviceClockMapper, DeviceStamp, FrameStamper, ReceiptConfig, TrackConfig, byte_arrival_s,
    feed_located, feed_whole_located,
};
use railcal::device::lidar::{Decoder, LidarSample, ScanFrame};
use railcal::model::Scan;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

/// LD06 packets per second: 4500 samples/s in packets of 12.
const LD_FRAME_HZ: f64 = 375.0;
/// Mapped times within this of the truth (a constant latency aside), once locked, with
/// millisecond timestamps: their quantisation alone is ±0.5 ms, and the envelope hugs the
/// low edge of the ticks a little unevenly as the ticks' phase drifts.
const QUANTISED_TOL_S: f64 = 1.3e-3;
/// … and in RMS (the quantisation alone: 0.29 ms).
const QUANTISED_RMS_S: f64 = 0.4e-3;
/// Turns of receipt timing left out of the figures: the rotation line locks (and may
/// re-lock once) in the first few.
const SETTLE_TURNS: usize = 5;
/// … and with the timestamps smoothed along the rotation.
const SMOOTHED_TOL_S: f64 = 1.2e-3;
/// … in RMS.
const SMOOTHED_RMS_S: f64 = 0.25e-3;
/// … and with continuous device times (the envelope alone; an adapter that flushes every
/// 16 ms leaves few frames with almost no delay, whose phase beats with the frames').
const ENVELOPE_TOL_S: f64 = 0.75e-3;

/// A device clock `drift` fast (relative) counting from `offset_ms` at host time 0.
#[derive(Clone, Copy)]
struct DeviceClock {
    drift: f64,
    offset_ms: f64,
}

impl DeviceClock {
    fn ms(&self, host_s: f64) -> f64 {
        self.offset_ms + host_s * 1000.0 * (1.0 + self.drift)
    }

    /// The timestamp a device sends: whole milliseconds, wrapping at 30000.
    fn timestamp(&self, host_s: f64) -> u16 {
        (self.ms(host_s).floor() as i64).rem_euclid(i64::from(TIMESTAMP_WRAP_MS)) as u16
    }
}

/// A USB-serial adapter and a host: bytes wait for the adapter's next flush (every
/// `flush_s`), then for the reader thread (exponential, mean 0.2 ms); 1 % of deliveries
/// are 20–80 ms late. Never early.
struct Adapter {
    rng: ChaCha20Rng,
    flush_s: f64,
    phase_s: f64,
}

impl Adapter {
    fn new(seed: u64) -> Self {
        let mut rng = ChaCha20Rng::seed_from_u64(seed);
        let flush_s = rng.random_range(0.001..0.016);
        let phase_s = rng.random_range(0.0..flush_s);
        Self {
            rng,
            flush_s,
            phase_s,
        }
    }

    fn delay_s(&mut self, t: f64) -> f64 {
        let to_flush = self.flush_s - (t - self.phase_s).rem_euclid(self.flush_s);
        let u: f64 = self.rng.random_range(1e-12..1.0);
        let reader = -0.2e-3 * u.ln();
        let spike = if self.rng.random_bool(0.01) {
            self.rng.random_range(0.02..0.08)
        } else {
            0.0
        };
        to_flush + reader + spike
    }
}

/// Errors (mapped − true, s) of the frames mapped after the settling time, and of every
/// frame mapped at all.
#[derive(Debug, Default)]
struct Errors {
    settled: Vec<f64>,
    all: Vec<f64>,
}

impl Errors {
    /// The constant latency: the median settled error.
    fn latency_s(&self) -> f64 {
        let mut v = self.settled.clone();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    }

    /// Worst |error − latency| after settling.
    fn worst_s(&self) -> f64 {
        let c = self.latency_s();
        self.settled.iter().fold(0.0, |m, e| m.max((e - c).abs()))
    }

    /// Worst |error − latency| of any mapped frame.
    fn any_worst_s(&self) -> f64 {
        let c = self.latency_s();
        self.all.iter().fold(0.0, |m, e| m.max((e - c).abs()))
    }

    /// RMS of error − latency after settling.
    fn rms_s(&self) -> f64 {
        let c = self.latency_s();
        let n = self.settled.len().max(1) as f64;
        (self.settled.iter().map(|e| (e - c).powi(2)).sum::<f64>() / n).sqrt()
    }
}

/// What the mapper is given of the device's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Given {
    /// Continuous device seconds (no quantisation, no wrap): the envelope alone.
    Continuous,
    /// The millisecond timestamps.
    Ticks,
    /// The timestamps and each frame's rotation (a steady 10 Hz).
    TicksAndRotation,
}

/// Runs a mapper over LD06 frames measured at host times `times` (true), received
/// through `adapter` (then through `received(true, receipt)`).
fn run_mapper(
    mapper: &mut DeviceClockMapper,
    clock: impl Fn(f64) -> DeviceClock,
    times: impl Iterator<Item = f64>,
    received: impl Fn(f64, f64) -> f64,
    adapter: &mut Adapter,
    settled: impl Fn(f64) -> bool,
    given: Given,
) -> Errors {
    let mut errors = Errors::default();
    for t in times {
        let c = clock(t);
        let h = received(t, t + adapter.delay_s(t));
        let mapped = match given {
            Given::Continuous => {
                let d = c.ms(t) / 1000.0;
                mapper.observe_device_s(d, h).map(|line| line.at(d))
            }
            Given::Ticks => mapper.observe_timestamp(c.timestamp(t), h),
            Given::TicksAndRotation => mapper.observe_frame(c.timestamp(t), Some(10.0 * t), h),
        };
        if let Some(m) = mapped {
            errors.all.push(m - t);
            if settled(t) {
                errors.settled.push(m - t);
            }
        }
    }
    errors
}

fn ld_frame_times(from_s: f64, to_s: f64) -> impl Iterator<Item = f64> {
    let n = ((to_s - from_s) * LD_FRAME_HZ) as usize;
    (0..n).map(move |k| from_s + k as f64 / LD_FRAME_HZ)
}

#[test]
fn device_clock_mapper_tracks_drift_through_bursts_over_a_three_minute_sweep() {
    let mut rng = ChaCha20Rng::seed_from_u64(9);
    let mut report = Vec::new();
    for (i, drift_ppm) in [-100.0, -37.0, 0.0, 61.0, 100.0].into_iter().enumerate() {
        let clock = DeviceClock {
            drift: drift_ppm * 1e-6,
            offset_ms: rng.random_range(0.0..30000.0),
        };
        for given in [Given::Continuous, Given::Ticks, Given::TicksAndRotation] {
            let mut mapper = DeviceClockMapper::new(30000, TrackConfig::device_clock(1.0));
            let mut adapter = Adapter::new(100 + i as u64);
            let errors = run_mapper(
                &mut mapper,
                |_| clock,
                ld_frame_times(0.0, 180.0),
                |_, h| h,
                &mut adapter,
                |t| t > 2.0,
                given,
            );
            let (tol, rms_tol) = match given {
                Given::Continuous => (ENVELOPE_TOL_S, f64::INFINITY),
                Given::Ticks => (QUANTISED_TOL_S, QUANTISED_RMS_S),
                Given::TicksAndRotation => (SMOOTHED_TOL_S, SMOOTHED_RMS_S),
            };
            report.push(format!(
                "{drift_ppm:+} ppm, flush {:.1} ms, {}: max {:.3} ms, rms {:.3} ms (latency {:.3} ms)",
                adapter.flush_s * 1e3,
                match given {
                    Given::Continuous => "continuous device time",
                    Given::Ticks => "ms timestamps",
                    Given::TicksAndRotation => "ms timestamps + rotation",
                },
                errors.worst_s() * 1e3,
                errors.rms_s() * 1e3,
                errors.latency_s() * 1e3,
            ));
            eprintln!("{}", report.last().unwrap());
            // Nearly every frame after the lock is mapped (the late spikes are not).
            assert!(errors.settled.len() > 175 * 370, "{drift_ppm} ppm");
            assert!(
                errors.worst_s() < tol,
                "{drift_ppm} ppm, {given:?}: worst {} ms < {} ms?",
                errors.worst_s() * 1e3,
                tol * 1e3
            );
            assert!(
                errors.rms_s() < rms_tol,
                "{given:?}: rms {}",
                errors.rms_s()
            );
            assert_eq!(mapper.stats().relocks, 0);
        }
    }
    eprintln!(
        "device clock mapper, 180 s, |mapped − true|:\n  {}",
        report.join("\n  ")
    );
}

#[test]
fn device_clock_mapper_unwraps_at_30000() {
    // Starts 100 ms before the wrap: the wrap comes before the lock and again every 30 s.
    let clock = DeviceClock {
        drift: 80e-6,
        offset_ms: 29_900.0,
    };
    let mut mapper = DeviceClockMapper::new(30000, TrackConfig::device_clock(1.0));
    let mut adapter = Adapter::new(3);
    let errors = run_mapper(
        &mut mapper,
        |_| clock,
        ld_frame_times(0.0, 95.0),
        |_, h| h,
        &mut adapter,
        |t| t > 1.5,
        Given::Ticks,
    );
    assert!(errors.worst_s() < QUANTISED_TOL_S, "{}", errors.worst_s());
    assert!(
        errors.any_worst_s() < QUANTISED_TOL_S,
        "{}",
        errors.any_worst_s()
    );
    assert_eq!(mapper.stats().relocks, 0);
    // An impossible timestamp (at or past the wrap) is ignored and counted.
    assert_eq!(mapper.observe_timestamp(30000, 95.0), None);
    assert_eq!(mapper.invalid_timestamps(), 1);
}

#[test]
fn a_device_counter_reset_relocks_and_no_mapped_time_is_wrong() {
    let clock = DeviceClock {
        drift: -90e-6,
        offset_ms: 5_000.0,
    };
    // At 20 s the device restarts counting from 0 (about 25 s of counter lost).
    let reset_s = 20.0;
    let after_reset = DeviceClock {
        drift: clock.drift,
        offset_ms: -reset_s * 1000.0 * (1.0 + clock.drift),
    };
    for given in [Given::Ticks, Given::TicksAndRotation] {
        let mut mapper = DeviceClockMapper::new(30000, TrackConfig::device_clock(1.0));
        let mut adapter = Adapter::new(4);
        let errors = run_mapper(
            &mut mapper,
            |t| if t < reset_s { clock } else { after_reset },
            ld_frame_times(0.0, 40.0),
            |_, h| h,
            &mut adapter,
            |t| t > reset_s + 1.5,
            given,
        );
        assert_eq!(mapper.stats().relocks, 1, "{given:?}: {:?}", mapper.stats());
        assert!(
            errors.settled.len() > 18 * 370,
            "{given:?}: mapped again after the reset"
        );
        assert!(errors.worst_s() < QUANTISED_TOL_S, "{}", errors.worst_s());
        // No frame, even around the reset, was mapped to a wrong time.
        assert!(
            errors.any_worst_s() < QUANTISED_TOL_S,
            "{given:?}: {}",
            errors.any_worst_s()
        );
    }
}

#[test]
fn a_gap_longer_than_the_wrap_relocks() {
    let clock = DeviceClock {
        drift: 40e-6,
        offset_ms: 1_000.0,
    };
    let mut mapper = DeviceClockMapper::new(30000, TrackConfig::device_clock(1.0));
    let mut adapter = Adapter::new(5);
    // 45 s of silence: the counter wrapped once and a half, which no unwrapping can see.
    let times = ld_frame_times(0.0, 10.0).chain(ld_frame_times(55.0, 70.0));
    let errors = run_mapper(
        &mut mapper,
        |_| clock,
        times,
        |_, h| h,
        &mut adapter,
        |t| t > 56.5,
        Given::Ticks,
    );
    assert_eq!(mapper.stats().relocks, 1, "{:?}", mapper.stats());
    assert!(errors.settled.len() > 13 * 370);
    assert!(
        errors.any_worst_s() < QUANTISED_TOL_S,
        "{}",
        errors.any_worst_s()
    );
}

#[test]
fn a_stalled_reader_catching_up_does_not_relock() {
    let clock = DeviceClock {
        drift: 100e-6,
        offset_ms: 12_345.0,
    };
    let mut mapper = DeviceClockMapper::new(30000, TrackConfig::device_clock(1.0));
    let mut adapter = Adapter::new(6);
    // The reader sleeps 600 ms at 10 s: everything measured meanwhile arrives at once.
    let stalled = |t: f64, h: f64| {
        if (10.0..10.6).contains(&t) {
            h.max(10.6)
        } else {
            h
        }
    };
    let errors = run_mapper(
        &mut mapper,
        |_| clock,
        ld_frame_times(0.0, 20.0),
        stalled,
        &mut adapter,
        |t| t > 1.5,
        Given::Ticks,
    );
    assert_eq!(mapper.stats().relocks, 0, "{:?}", mapper.stats());
    assert!(mapper.stats().rejected > 0, "the stall was seen");
    assert!(errors.worst_s() < QUANTISED_TOL_S, "{}", errors.worst_s());
    assert!(
        errors.any_worst_s() < QUANTISED_TOL_S,
        "{}",
        errors.any_worst_s()
    );
}

/// Bytes on the wire: `revs` revolutions of Delta-2 frames (16 frames of 30 returns, 10 Hz
/// nominal), each frame sent right after its last return was measured; `turn_s(r)` is how
/// long revolution r takes. Returns the bytes, each byte's arrival time, and each return's
/// true measurement time in stream order.
fn delta_wire(
    revs: usize,
    baud: f64,
    turn_s: impl Fn(usize) -> f64,
) -> (Vec<u8>, Vec<f64>, Vec<f64>) {
    let truth = pty::scene_revolutions(1).remove(0);
    let rev_bytes = pty::delta_revolution(&truth);
    assert_eq!(rev_bytes.len() % 16, 0);
    let frame_len = rev_bytes.len() / 16;
    let byte_s = 10.0 / baud;
    let (mut bytes, mut arrival, mut sample_t) = (Vec::new(), Vec::new(), Vec::new());
    let mut t0 = 0.0;
    for r in 0..revs {
        let period = turn_s(r);
        for f in 0..16 {
            let first = t0 + period * (f * 30) as f64 / 480.0;
            let last = t0 + period * (f * 30 + 29) as f64 / 480.0;
            sample_t.extend((0..30).map(|i| first + (last - first) * f64::from(i) / 29.0));
            let frame = &rev_bytes[f * frame_len..(f + 1) * frame_len];
            for (j, &b) in frame.iter().enumerate() {
                bytes.push(b);
                arrival.push(last + (j + 1) as f64 * byte_s);
            }
        }
        t0 += period;
    }
    (bytes, arrival, sample_t)
}

/// Feeds `bytes` in random chunks as a reader would (each stamped on receipt, after the
/// adapter's delay, never before the previous stamp) through the same pieces as the serial
/// lidar: located frames, byte arrival, the stamper, the assembler. Returns the scans,
/// every return's time, and (for comparison) every return stamped with its chunk's receipt.
fn read_in_chunks(
    bytes: &[u8],
    arrival: &[f64],
    baud: f64,
    seed: u64,
) -> (Vec<Scan>, Vec<f64>, Vec<f64>) {
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    let mut adapter = Adapter::new(seed);
    let mut decoder = Delta2Decoder::new();
    let mut stamper = FrameStamper::receipt(ReceiptConfig::default(), 1.0);
    let mut assembler = RevolutionAssembler::new(Mounting::default());
    let (mut scans, mut all_times, mut chunk_times) = (Vec::new(), Vec::new(), Vec::new());
    let mut last_stamp = f64::NEG_INFINITY;
    let mut at = 0;
    while at < bytes.len() {
        let n = rng.random_range(1..=512).min(bytes.len() - at);
        let chunk = &bytes[at..at + n];
        let last_arrival = arrival[at + n - 1];
        let stamp = (last_arrival + adapter.delay_s(last_arrival)).max(last_stamp);
        last_stamp = stamp;
        let mut frames = Vec::new();
        feed_located(chunk, |b, out| decoder.feed(b, out), &mut frames);
        for (end, frame) in &frames {
            let mut times = Vec::new();
            let received = byte_arrival_s(stamp, n, *end, 10.0 / baud);
            stamper.stamp_frame(frame.samples(), None, received, &mut times);
            all_times.extend_from_slice(&times);
            chunk_times.extend(times.iter().map(|_| stamp));
            assembler.push_frame_timed(frame, &times, &mut scans);
        }
        at += n;
    }
    (scans, all_times, chunk_times)
}

/// The spread of (stamped − true) over the returns after the first `skip`, the constant
/// latency removed: (worst |deviation from the median|, rms).
fn spread(stamped: &[f64], truth: &[f64], skip: usize) -> (f64, f64) {
    assert_eq!(stamped.len(), truth.len());
    let mut res: Vec<f64> = stamped
        .iter()
        .zip(truth)
        .skip(skip)
        .map(|(s, t)| s - t)
        .collect();
    assert!(!res.is_empty());
    let mut sorted = res.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    for r in &mut res {
        *r -= median;
    }
    let worst = res.iter().fold(0.0f64, |m, r| m.max(r.abs()));
    let rms = (res.iter().map(|r| r * r).sum::<f64>() / res.len() as f64).sqrt();
    (worst, rms)
}

#[test]
fn receipt_timing_of_a_randomly_chunked_stream_follows_the_rotation() {
    let baud = 230_400.0;
    let mut report = Vec::new();
    for seed in 0..8 {
        let (bytes, arrival, truth) = delta_wire(60, baud, |_| 0.1);
        let (scans, times, chunk_times) = read_in_chunks(&bytes, &arrival, baud, seed);
        assert_eq!(times.len(), truth.len(), "one time per return");
        assert!(times.windows(2).all(|w| w[1] >= w[0]), "non-decreasing");
        assert!(scans.len() >= 58, "{} revolutions", scans.len());
        for s in &scans {
            let t = s.t_s.as_ref().unwrap();
            assert_eq!(t.len(), s.angle_deg.len());
            assert!(t.windows(2).all(|w| w[1] >= w[0]));
        }
        // Once locked, every return near its truth (a constant latency aside), and far
        // nearer than its chunk's receipt.
        let (worst, rms) = spread(&times, &truth, SETTLE_TURNS * 480);
        let (chunk_worst, chunk_rms) = spread(&chunk_times, &truth, SETTLE_TURNS * 480);
        let flush_s = Adapter::new(seed).flush_s;
        report.push(format!(
            "adapter flush {:4.1} ms: max {:.3} ms, rms {:.3} ms (chunk receipt: max {:.3} ms, rms {:.3} ms)",
            flush_s * 1e3,
            worst * 1e3,
            rms * 1e3,
            chunk_worst * 1e3,
            chunk_rms * 1e3
        ));
        eprintln!("{}", report.last().unwrap());
        assert!(worst < 6e-3, "seed {seed}: worst {} ms", worst * 1e3);
        assert!(rms < 1.2e-3, "seed {seed}: rms {} ms", rms * 1e3);
        assert!(rms < chunk_rms / 2.0, "seed {seed}: {rms} vs {chunk_rms}");
    }
    eprintln!(
        "receipt timing, Delta-2 at 10 Hz, |t − true − latency|:\n  {}",
        report.join("\n  ")
    );
}

#[test]
fn receipt_timing_under_motor_speed_wander() {
    // ±1 % speed, changing over a 2 s cycle: the rotation is then not a steady clock, and
    // the straight line over the window bends away from it (what the module docs warn of:
    // prefer a device clock where there is one). This pins down how far.
    let baud = 230_400.0;
    let (bytes, arrival, truth) = delta_wire(80, baud, |r| {
        0.1 / (1.0 + 0.01 * (std::f64::consts::PI * r as f64 * 0.1).sin())
    });
    // A quick adapter (seed 0: 1.4 ms flushes), so that the wander shows.
    let (_, times, _) = read_in_chunks(&bytes, &arrival, baud, 0);
    assert!(times.windows(2).all(|w| w[1] >= w[0]));
    let (worst, rms) = spread(&times, &truth, SETTLE_TURNS * 480);
    eprintln!(
        "receipt timing, ±1 % speed wander over 2 s: max {:.3} ms, rms {:.3} ms",
        worst * 1e3,
        rms * 1e3
    );
    assert!(worst < 8e-3, "worst {} ms", worst * 1e3);
    assert!(rms < 3e-3, "rms {} ms", rms * 1e3);
}

/// An LD06 packet of 12 returns starting at clockwise angle `start_cdeg`.
fn ld_packet(start_cdeg: u32, timestamp_ms: u16, speed: u16) -> Vec<u8> {
    let m = LdMessage::Measurement(LdMeasurement {
        speed_deg_per_s: speed,
        start_angle_cdeg: (start_cdeg % 36000) as u16,
        end_angle_cdeg: ((start_cdeg + 11 * 75) % 36000) as u16,
        points: [LdPoint {
            distance_mm: 1000,
            intensity: 100,
        }; 12],
        timestamp_ms,
        ..LdMeasurement::default()
    });
    let mut out = Vec::new();
    ldrobot::encode_frame(&m, &mut out);
    out
}

/// Runs any bytes through the LD06 path of the serial lidar (located frames, the device
/// clock stamper, the assembler) in the given chunks; checks the invariants.
fn ld_path_invariants(bytes: &[u8], cuts: &[usize], stamps: &[f64]) {
    let mut decoder = LdDecoder::new();
    let mut stamper = FrameStamper::device_clock(TIMESTAMP_WRAP_MS, ReceiptConfig::default(), 1.0);
    let mut assembler = RevolutionAssembler::new(Mounting::default());
    let mut scans = Vec::new();
    let mut prev = f64::NEG_INFINITY;
    let mut at = 0;
    for (i, &cut) in cuts.iter().chain(std::iter::once(&bytes.len())).enumerate() {
        let end = cut.clamp(at, bytes.len());
        let chunk = &bytes[at..end];
        let stamp = stamps.get(i % stamps.len().max(1)).copied().unwrap_or(0.0);
        let mut frames: Vec<(usize, LdFrame)> = Vec::new();
        feed_located(chunk, |b, out| decoder.feed(b, out), &mut frames);
        for (e, f) in &frames {
            let device = match f.message {
                LdMessage::Measurement(m) => Some(DeviceStamp {
                    timestamp_ms: m.timestamp_ms,
                    speed_deg_per_s: m.speed_deg_per_s,
                }),
                _ => None,
            };
            let mut times = Vec::new();
            stamper.stamp_frame(
                f.samples(),
                device,
                byte_arrival_s(stamp, chunk.len(), *e, 4e-5),
                &mut times,
            );
            assert_eq!(times.len(), f.samples().len());
            for &t in &times {
                assert!(t >= prev || !prev.is_finite(), "{t} after {prev}");
                prev = t;
            }
            assembler.push_frame_timed(f, &times, &mut scans);
        }
        at = end;
    }
    for s in &scans {
        let t = s.t_s.as_ref().unwrap();
        assert_eq!(t.len(), s.angle_deg.len());
        assert!(t.windows(2).all(|w| w[1] >= w[0]));
    }
}

/// The samples of located frames equal those of one whole feed (the decoder contract
/// `feed_located` relies on).
#[test]
fn located_frames_are_the_frames_of_one_feed() {
    let mut bytes = vec![0x54, 0x00, 0x11];
    for p in 0..90u16 {
        let p32 = u32::from(p);
        bytes.extend(ld_packet(p32 * 900, p * 3, 3600));
        if p % 7 == 0 {
            bytes.extend([0x54, 0x2C, 0x01]);
        }
    }
    let mut whole = Vec::new();
    LdDecoder::new().feed(&bytes, &mut whole);
    let mut located = Vec::new();
    let mut d = LdDecoder::new();
    feed_located(&bytes, |b, out| d.feed(b, out), &mut located);
    assert_eq!(located.len(), whole.len());
    assert!(whole.len() >= 80);
    for ((end, f), g) in located.iter().zip(&whole) {
        assert_eq!(f, g);
        // A frame ends with its CRC byte, which is a complete packet's last byte.
        assert!(*end >= ldrobot::MEASUREMENT_LEN - 1);
        assert_eq!(
            ldrobot::crc8(&bytes[end + 1 - ldrobot::MEASUREMENT_LEN..*end]),
            bytes[*end]
        );
    }
}

/// Fed whole, every frame of a chunk is tagged with where the consumed bytes end: exactly
/// the last frame's last byte when a partial frame follows it.
#[test]
fn whole_chunks_locate_their_last_frame() {
    let mut bytes = Vec::new();
    for p in 0..5u32 {
        bytes.extend(ld_packet(p * 900, p as u16, 3600));
    }
    let cut = 3 * ldrobot::MEASUREMENT_LEN + 10;
    let mut d = LdDecoder::new();
    let mut located = Vec::new();
    feed_whole_located(&mut d, &bytes[..cut], &mut located);
    assert_eq!(located.len(), 3);
    assert!(
        located
            .iter()
            .all(|(end, _)| *end == 3 * ldrobot::MEASUREMENT_LEN - 1)
    );
    located.clear();
    feed_whole_located(&mut d, &bytes[cut..], &mut located);
    assert_eq!(located.len(), 2);
    assert_eq!(located[1].0, bytes.len() - cut - 1);
    // Nothing completed: nothing tagged, whatever the chunk.
    located.clear();
    feed_whole_located(&mut d, &[], &mut located);
    feed_whole_located(&mut d, &[0x54], &mut located);
    assert!(located.is_empty());
}

#[test]
fn an_untimed_sample_untimes_its_revolution_only() {
    let mut a = RevolutionAssembler::new(Mounting::default());
    let mut scans = Vec::new();
    for k in 0..1300u32 {
        let s = LidarSample {
            angle_deg: f64::from(k % 400) * 0.9,
            range_mm: 1.0,
            intensity: 0.0,
        };
        // One sample of the second revolution comes without a time.
        let t = (k != 950).then_some(f64::from(k) * 1e-3);
        scans.extend(a.push_timed(s, t, false));
    }
    assert_eq!(scans.len(), 2);
    assert!(scans[0].t_s.as_ref().is_some_and(|t| t.len() == 400));
    assert!(scans[1].t_s.is_none());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Any bytes, cut anywhere, with any stamps (even not finite): nothing panics, one
    /// time per return, non-decreasing.
    #[test]
    fn any_bytes_any_stamps_never_panic(
        noise in proptest::collection::vec(any::<u8>(), 0..2000),
        cuts in proptest::collection::vec(0usize..2000, 0..20),
        stamps in proptest::collection::vec(prop_oneof![
            -1e3f64..1e3, Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)
        ], 1..8),
    ) {
        let mut cuts = cuts;
        cuts.sort_unstable();
        ld_path_invariants(&noise, &cuts, &stamps);
    }

    /// A valid LD06 stream (timestamps wrapping, a reset, jumps) split at random points
    /// and stamped by a jittery receiver: every revolution has one non-decreasing time
    /// per return.
    #[test]
    fn ld06_stream_split_anywhere_keeps_times_parallel_and_ordered(
        packets in 100usize..400,
        start_ms in 0u16..30000,
        reset_at in 0usize..400,
        split_seed in any::<u64>(),
    ) {
        let mut rng = ChaCha20Rng::seed_from_u64(split_seed);
        let mut bytes = Vec::new();
        let mut ends = Vec::new();
        for p in 0..packets {
            let ms = if p >= reset_at { (p - reset_at) * 2 } else { usize::from(start_ms) + p * 2 };
            bytes.extend(ld_packet((p * 900) as u32, (ms % 30000) as u16, 3600));
            ends.push(bytes.len());
        }
        let mut cuts: Vec<usize> = (0..rng.random_range(1..60)).map(|_| rng.random_range(0..bytes.len())).collect();
        cuts.sort_unstable();
        let stamps: Vec<f64> = (0..=cuts.len())
            .map(|i| i as f64 * 0.01 + rng.random_range(0.0..0.02))
            .collect();
        ld_path_invariants(&bytes, &cuts, &stamps);
    }
}
