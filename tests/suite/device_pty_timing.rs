//! Return timing end to end: an LD06 behind a pseudo-terminal, paced in real time with its
//! own drifting, wrapping millisecond clock and written in bursts, read by the serial
//! lidar on the test's [`Clock`]. Every revolution must carry one non-decreasing time per
//! return, advancing at the revolution rate, and (once the device clock is locked) match
//! when the emulator measured each return. Run with `--nocapture` for the figures.
#![allow(clippy::unwrap_used)]

use crate::common::pty::{self, Pty};

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use railcal::device::clock::Clock;
use railcal::device::lidar::ldrobot::{self, LdMeasurement, LdMessage, LdPoint};
use railcal::device::port::Protocol;
use railcal::device::serial_lidar::{SerialLidar, SerialLidarConfig};
use railcal::model::Scan;

/// Returns per revolution (12 per packet, 40 packets), 0.75° apart.
const PER_TURN: usize = 480;
/// Revolutions per second.
const TURN_HZ: f64 = 10.0;
/// Returns per second.
const SAMPLE_HZ: f64 = PER_TURN as f64 * TURN_HZ;
/// The device's clock runs this much fast.
const DRIFT: f64 = 100e-6;
/// Its millisecond counter at the first return: it wraps 0.4 s later.
const DEVICE_START_MS: f64 = 29_600.0;
/// How often the emulator writes what it has measured (an adapter's bursts).
const BURST: Duration = Duration::from_millis(8);
/// How long the test reads.
const READ_S: f64 = 3.5;
/// Revolutions that start before this (from the first return) are left out of the
/// accuracy figures: the device clock locks after 1 s of timestamps.
const LOCKED_AFTER_S: f64 = 1.5;

/// True time (clock seconds) of global return k, the first at `t0`.
fn true_time(t0: f64, k: usize) -> f64 {
    t0 + k as f64 / SAMPLE_HZ
}

/// Packet p (returns 12p … 12p + 11), stamped with the device time of its last return.
fn packet(t0: f64, p: usize) -> Vec<u8> {
    let first = 12 * p;
    let last_t = true_time(t0, first + 11) - t0;
    let device_ms = DEVICE_START_MS + last_t * 1000.0 * (1.0 + DRIFT);
    let j = first % PER_TURN;
    let m = LdMessage::Measurement(LdMeasurement {
        speed_deg_per_s: 3600,
        start_angle_cdeg: (j * 75) as u16,
        end_angle_cdeg: ((j + 11) * 75 % 36000) as u16,
        points: [LdPoint {
            distance_mm: 2000,
            intensity: 200,
        }; 12],
        timestamp_ms: (device_ms.floor() as u64 % u64::from(ldrobot::TIMESTAMP_WRAP_MS)) as u16,
        ..LdMeasurement::default()
    });
    let mut out = Vec::new();
    ldrobot::encode_frame(&m, &mut out);
    out
}

/// An LD06 that measures in real time from `t0` on `clock` and writes every `BURST`.
fn paced_ld06(clock: Clock, t0: f64) -> Pty {
    Pty::spawn("emu-ld06-timed", move |mut master, stop| {
        let mut p = 0;
        while !stop.load(Ordering::SeqCst) {
            let now = clock.now_s();
            let mut bytes = Vec::new();
            while true_time(t0, 12 * p + 11) <= now {
                bytes.extend(packet(t0, p));
                p += 1;
            }
            if !bytes.is_empty() && !pty::write_all(&mut master, &bytes, stop) {
                break;
            }
            std::thread::sleep(BURST);
        }
    })
}

/// Our angle back to the device's (clockwise) beam index.
fn beam(angle_deg: f64) -> usize {
    ((360.0 - angle_deg).rem_euclid(360.0) / 0.75).round() as usize % PER_TURN
}

#[test]
fn ld06_over_pty_times_every_return_by_its_own_clock() {
    let clock = Clock::real();
    let t0 = clock.now_s() + 0.2;
    let emu = paced_ld06(clock, t0);
    let mut cfg = SerialLidarConfig::new(Protocol::Ld06, &emu.path);
    cfg.clock = clock;
    cfg.detect_window = Duration::from_secs(3);
    cfg.silence = Duration::from_secs(3);
    let mut lidar = SerialLidar::open(&cfg).unwrap();
    let started = Instant::now();
    let mut scans: Vec<Scan> = Vec::new();
    while clock.now_s() < t0 + READ_S {
        assert!(started.elapsed() < Duration::from_secs(20), "too slow");
        if let Some((scan, _)) = lidar.read_revolution(Duration::from_millis(100)).unwrap() {
            scans.push(scan);
        }
    }
    assert!(scans.len() >= 25, "{} revolutions", scans.len());

    // One time per return, non-decreasing within and across revolutions.
    let mut last = f64::NEG_INFINITY;
    for s in &scans {
        let t = s.t_s.as_ref().expect("every revolution is timed");
        assert_eq!(t.len(), s.angle_deg.len());
        assert_eq!(t.len(), PER_TURN);
        assert!(t[0] >= last, "{} after {last}", t[0]);
        assert!(t.windows(2).all(|w| w[1] >= w[0]));
        last = t[PER_TURN - 1];
    }

    // Each return against when it was measured (a constant latency aside).
    let mut residuals = Vec::new();
    let mut starts = Vec::new();
    for s in &scans {
        let t = s.t_s.as_ref().unwrap();
        if t[0] < t0 + LOCKED_AFTER_S {
            continue;
        }
        starts.push(t[0]);
        for (&a, &ts) in s.angle_deg.iter().zip(t) {
            let j = beam(a);
            let turn = ((ts - t0 - j as f64 / SAMPLE_HZ) * TURN_HZ)
                .round()
                .max(0.0) as usize;
            residuals.push(ts - true_time(t0, turn * PER_TURN + j));
        }
    }
    assert!(starts.len() >= 15, "{} locked revolutions", starts.len());
    let mut sorted = residuals.clone();
    sorted.sort_by(f64::total_cmp);
    let latency = sorted[sorted.len() / 2];
    let worst = residuals
        .iter()
        .fold(0.0f64, |m, r| m.max((r - latency).abs()));
    let rms = (residuals.iter().map(|r| (r - latency).powi(2)).sum::<f64>()
        / residuals.len() as f64)
        .sqrt();
    // Revolutions advance at the rotation rate (true host seconds, not the device's fast
    // ones).
    let periods: Vec<f64> = starts.windows(2).map(|w| w[1] - w[0]).collect();
    let period_worst = periods
        .iter()
        .fold(0.0f64, |m, p| m.max((p - 1.0 / TURN_HZ).abs()));
    let stats = lidar.stats();
    eprintln!(
        "LD06 over a pty, {} revolutions: |t − true − {:.3} ms| max {:.3} ms, rms {:.3} ms; revolution period within {:.3} ms of 100 ms; {:?}",
        starts.len(),
        latency * 1e3,
        worst * 1e3,
        rms * 1e3,
        period_worst * 1e3,
        stats.timing
    );
    assert!(stats.timing.device_clock_frames > 500, "{:?}", stats.timing);
    assert!(worst < 2e-3, "worst {} ms", worst * 1e3);
    assert!(
        period_worst < 2e-3,
        "period off by {} ms",
        period_worst * 1e3
    );
    assert!(latency.abs() < 0.05, "latency {latency}");
}
