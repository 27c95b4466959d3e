//! Device emulators behind pseudo-terminals (`serialport::TTYPort::pair`): the app opens
//! the slave path exactly as it would open /dev/ttyUSB0; an emulator thread owns the
//! master. Dropping the master (the thread ending) is "unplugging the cable".
#![allow(clippy::unwrap_used, dead_code)]

use std::io::{Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use railcal::device::lidar::LidarSample;
use railcal::device::lidar::delta2::{
    self, CheckKind, Delta2Measurement, Delta2Message, Delta2Point,
};
use railcal::device::lidar::ldrobot::{self, LdMeasurement, LdMessage, LdPoint};
use railcal::device::lidar::rplidar::{EmulatorMode, RplidarEmulator};
use railcal::device::lidar::ydlidar::{YdEmulator, YdModel};
use railcal::device::rail::GrblEmulator;
use railcal::model::Scan;
use serialport::{SerialPort, TTYPort};

/// Beams per simulated revolution (0.75° apart: 16 Delta frames of 30, 40 LD packets of 12).
pub const BEAMS: usize = 480;
/// Angle between beams, degrees.
pub const STEP_DEG: f64 = 0.75;

/// The simulated scene as the lidar sees it: `revs` revolutions of the paper-like scene,
/// beams at k·0.75° counter-clockwise from 0°, noise-free.
pub fn scene_revolutions(revs: usize) -> Vec<Scan> {
    let mut cfg = railcal::sim::scenario("paper-like").unwrap().noise_free();
    cfg.lidar.angle_step_deg = STEP_DEG;
    cfg.lidar.random_start = false;
    cfg.lidar.beam_half_angle_deg = 0.0;
    let mut lidar = railcal::sim::VirtualLidar::new(&cfg, 7).unwrap();
    let out: Vec<Scan> = (0..revs).map(|_| lidar.revolution(0.0)).collect();
    for s in &out {
        assert_eq!(s.range_mm.len(), BEAMS);
        assert!(s.valid_count() > 100, "the scene must have returns");
    }
    out
}

/// The range of `truth` at our angle `angle_deg` (nearest beam).
pub fn truth_range(truth: &Scan, angle_deg: f64) -> f64 {
    let k = (angle_deg / STEP_DEG).round() as usize % BEAMS;
    truth.range_mm[k]
}

/// Our beam index k for vendor (clockwise) beam j: θ_ours = −θ_vendor.
fn ours_index(j: usize) -> usize {
    (BEAMS - j % BEAMS) % BEAMS
}

/// One revolution as 16 Delta-2 measurement frames (3N+5 layout, 30 points each).
pub fn delta_revolution(truth: &Scan) -> Vec<u8> {
    let mut out = Vec::new();
    for f in 0..16u16 {
        let points = (0..30usize)
            .map(|i| {
                let r = truth.range_mm[ours_index(usize::from(f) * 30 + i)];
                Delta2Point {
                    signal: 100,
                    distance_q2: (r * 4.0).round().clamp(0.0, 65535.0) as u16,
                }
            })
            .collect();
        let m = Delta2Message::Measurement(Delta2Measurement {
            speed_x20_rps: 200,
            zero_offset_cdeg: 0,
            start_angle_cdeg: f * 2250,
            end_angle_cdeg: None,
            points,
        });
        delta2::encode_frame(1, &m, CheckKind::Sum16, &mut out).unwrap();
    }
    out
}

/// One revolution as 40 LDROBOT packets of 12 points.
pub fn ld_revolution(truth: &Scan) -> Vec<u8> {
    let mut out = Vec::new();
    for p in 0..40usize {
        let mut points = [LdPoint::default(); 12];
        for (i, pt) in points.iter_mut().enumerate() {
            let r = truth.range_mm[ours_index(p * 12 + i)];
            *pt = LdPoint {
                distance_mm: r.round().clamp(0.0, 65535.0) as u16,
                intensity: 200,
            };
        }
        let m = LdMessage::Measurement(LdMeasurement {
            speed_deg_per_s: 3600,
            start_angle_cdeg: (p * 12 * 75) as u16,
            end_angle_cdeg: ((p * 12 + 11) * 75) as u16,
            points,
            timestamp_ms: (p * 3) as u16,
            ..LdMeasurement::default()
        });
        ldrobot::encode_frame(&m, &mut out);
    }
    out
}

/// A revolution in our convention, for the RPLIDAR emulator.
pub fn samples(truth: &Scan) -> Vec<LidarSample> {
    (0..truth.range_mm.len())
        .map(|k| LidarSample {
            angle_deg: truth.angle_deg[k],
            range_mm: truth.range_mm[k],
            intensity: 40.0,
        })
        .collect()
}

/// An emulator thread on the master side of a pseudo-terminal.
pub struct Pty {
    /// The slave path the app opens.
    pub path: String,
    stop: Arc<AtomicBool>,
    join: Option<JoinHandle<()>>,
    /// Kept open so the pty stays usable until the app opens it.
    _slave: TTYPort,
}

impl Pty {
    /// Runs `body(master, stop)` on a thread; the master closes when `body` returns.
    pub fn spawn(name: &str, body: impl FnOnce(TTYPort, &AtomicBool) + Send + 'static) -> Pty {
        let (mut master, slave) = TTYPort::pair().unwrap();
        master.set_timeout(Duration::from_millis(20)).unwrap();
        let path = slave.name().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let join = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || body(master, &flag))
            .unwrap();
        Pty {
            path,
            stop,
            join: Some(join),
            _slave: slave,
        }
    }

    /// Waits (bounded) for the emulator thread to end by itself (e.g. after unplugging).
    pub fn wait_finished(&mut self, within: Duration) -> bool {
        let t = Instant::now();
        while t.elapsed() < within {
            if self.join.as_ref().is_none_or(|j| j.is_finished()) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(j) = self.join.take() {
            j.join().ok();
        }
    }
}

/// Writes all of `bytes`, retrying timeouts (a full pty buffer) until `stop`.
/// `false` when stopped or the slave side is gone.
pub fn write_all(master: &mut TTYPort, mut bytes: &[u8], stop: &AtomicBool) -> bool {
    while !bytes.is_empty() {
        if stop.load(Ordering::SeqCst) {
            return false;
        }
        match master.write(bytes) {
            Ok(n) => bytes = &bytes[n..],
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => return false,
        }
    }
    true
}

/// A streaming lidar (Delta-2, LDROBOT, or any bytes): writes `revolution(i)` for
/// i = 0, 1, … until stopped; with `unplug_after = Some(n)`, closes the master after n.
pub fn streaming(
    name: &str,
    mut revolution: impl FnMut(usize) -> Vec<u8> + Send + 'static,
    unplug_after: Option<usize>,
) -> Pty {
    Pty::spawn(name, move |mut master, stop| {
        let mut i = 0;
        while !stop.load(Ordering::SeqCst) {
            if unplug_after.is_some_and(|n| i >= n) {
                break;
            }
            let bytes = revolution(i);
            if !write_all(&mut master, &bytes, stop) {
                break;
            }
            i += 1;
            // About 100 revolutions/s at most: a fast lidar, without flooding two cores.
            std::thread::sleep(Duration::from_millis(10));
        }
        // Returning drops the master: the cable is pulled.
    })
}

/// An RPLIDAR answering requests through the `rplidar` branch's emulator and streaming
/// `revolution(i)` while scanning.
pub fn rplidar(
    name: &str,
    revolution: impl FnMut(usize) -> Vec<LidarSample> + Send + 'static,
) -> Pty {
    rplidar_with(name, RplidarEmulator::new(), revolution)
}

/// As [`rplidar`], with this emulator (its scan modes, info, motor board).
pub fn rplidar_with(
    name: &str,
    mut emu: RplidarEmulator,
    mut revolution: impl FnMut(usize) -> Vec<LidarSample> + Send + 'static,
) -> Pty {
    answering(name, move |input, i| {
        if let Some(bytes) = input {
            emu.receive(bytes);
        }
        let pushed = emu.mode() != EmulatorMode::Idle && emu.push_revolution(&revolution(i));
        (pushed, emu.take_output())
    })
}

/// A request/response device on a pty: `turn(read bytes, revolutions pushed so far)` feeds
/// what the app wrote and returns (pushed a revolution, bytes to write), until stopped.
fn answering(
    name: &str,
    mut turn: impl FnMut(Option<&[u8]>, usize) -> (bool, Vec<u8>) + Send + 'static,
) -> Pty {
    Pty::spawn(name, move |mut master, stop| {
        let mut buf = [0u8; 256];
        let mut i = 0;
        while !stop.load(Ordering::SeqCst) {
            let input = match master.read(&mut buf) {
                Ok(n) => Some(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => None,
                Err(_) => {
                    // No slave open yet (EIO) or a hiccup: try again shortly.
                    std::thread::sleep(Duration::from_millis(2));
                    None
                }
            };
            let (pushed, out) = turn(input, i);
            if pushed {
                i += 1;
            }
            if !out.is_empty() && !write_all(&mut master, &out, stop) {
                break;
            }
        }
    })
}

/// A YDLIDAR `model` through the `ydlidar` module's emulator: answers `A5 xx` commands and
/// streams `revolution(i)` while scanning (an X2 from the start), about 100 revolutions/s.
pub fn ydlidar(
    name: &str,
    model: YdModel,
    mut revolution: impl FnMut(usize) -> Vec<LidarSample> + Send + 'static,
) -> Pty {
    let mut emu = YdEmulator::new(model);
    answering(name, move |input, i| {
        if let Some(bytes) = input {
            emu.receive(bytes);
        }
        let pushed = emu.push_revolution(&revolution(i));
        (pushed, emu.take_output())
    })
}

/// A GRBL controller: the `grbl` branch's emulator in real time; `hook` runs every turn
/// (to inject alarms, garbage, or unplug by returning `false`).
pub fn grbl(
    name: &str,
    mut emu: GrblEmulator,
    mut hook: impl FnMut(&mut GrblEmulator) -> bool + Send + 'static,
) -> Pty {
    Pty::spawn(name, move |mut master, stop| {
        master.set_timeout(Duration::from_millis(2)).unwrap();
        let mut buf = [0u8; 256];
        let mut last = Instant::now();
        while !stop.load(Ordering::SeqCst) {
            match master.read(&mut buf) {
                Ok(n) => emu.receive(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(_) => std::thread::sleep(Duration::from_millis(2)),
            }
            let now = Instant::now();
            emu.advance((now - last).as_secs_f64());
            last = now;
            if !hook(&mut emu) {
                break;
            }
            let out = emu.take_output();
            if !out.is_empty() && !write_all(&mut master, &out, stop) {
                break;
            }
        }
    })
}
