//! Scaling of sphere finding and of the whole `railcal solve` over the session's size and
//! the scene's clutter: a table over 35 / 300 / 1200 stops at 500 and 2000 rays per
//! revolution, for the stress scenarios.
//!
//! Every case is simulated (seed 1, the scenario densified over the same rail span, see
//! [`railcal::sim::densified`]), written to a session file, and measured in a child process
//! of its own, so that its peak memory is its own:
//! - `find`: `pipeline::find` on the session read from the file, and per valid return;
//! - `solve`: the real command line `railcal solve FILE --out CALIB` run in-process (read,
//!   find, solve, write);
//! - times are CPU time of the (single) thread (`CLOCK_THREAD_CPUTIME_ID`), so that other
//!   work on a shared machine does not count: the least mean of 5 batches of at least 3
//!   runs and 60 ms each (other work's cache pressure still slows a batch, and the least is
//!   the one it slowed least), and the least of 3 rounds over the whole table (`--rounds N`): the
//!   shared machine has slow spells of tens of seconds, which a round robin lets every
//!   case be measured outside of;
//! - `peak heap`: the most the child's heap held during the first `solve` (a counting
//!   allocator around the system's: the data the solve keeps, whatever pages of the
//!   program's code it touches), against the file's size;
//! - `peak`: the child's VmHWM (/proc/self/status) after the first `solve`, against the
//!   file's size; `start` is its resident size before reading anything (the program), and
//!   `(peak − start) / file` what reading and solving the session added, against its size.
//!
//! Everything runs on one thread. Quote it from a release build:
//!
//! ```sh
//! cargo run --release --example find_scaling            # the full table
//! cargo run --release --example find_scaling -- --quick # 35 and 300 stops only
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use railcal::cli::{Output, run};
use railcal::files::{read_session, write_session};
use railcal::pipeline::{self, CalibrateOptions};
use railcal::sim::{densified, scenario, simulate};

/// The system allocator, counting the bytes it holds now and at most (for `peak heap`).
struct Counting;

static HELD: AtomicUsize = AtomicUsize::new(0);
static MOST_HELD: AtomicUsize = AtomicUsize::new(0);

fn held(grow: usize) {
    let now = HELD.fetch_add(grow, Ordering::Relaxed) + grow;
    MOST_HELD.fetch_max(now, Ordering::Relaxed);
}

// SAFETY: every call is passed on to the system allocator unchanged; only counters move.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract for `alloc` is passed on as it is.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            held(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract for `dealloc` is passed on as it is.
        unsafe { System.dealloc(ptr, layout) };
        HELD.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: the caller's contract for `realloc` is passed on as it is.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            HELD.fetch_sub(layout.size(), Ordering::Relaxed);
            held(new_size);
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The scenes measured: the paper-like reference and the stress scenarios.
const SCENES: &[&str] = &[
    "paper-like",
    "room-pole",
    "poles-legs",
    "second-ball",
    "walking-legs",
    "wall-behind",
];
const STOPS: &[usize] = &[35, 300, 1200];
const RAYS: &[usize] = &[500, 2000];
const REPEATS: usize = 3;
/// Rounds over the whole table (`--rounds N`).
const ROUNDS: usize = 3;
/// Least CPU time a batch pools.
const MIN_CPU: Duration = Duration::from_millis(60);
/// Batches a measurement takes the least of.
const BATCHES: usize = 5;

/// A line of /proc/self/status in kB ("VmHWM", "VmRSS"), or 0 where there is none.
fn status_kb(field: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|x| x.parse().ok())
        })
        .unwrap_or(0)
}

/// CPU time this thread has run: `clock_gettime(CLOCK_THREAD_CPUTIME_ID)`, which brings
/// the thread's runtime up to date when read (/proc/thread-self/schedstat advances in
/// scheduler ticks of a few ms on this machine's kernel, a coarse clock for runs of a few
/// ms); the wall clock where it fails.
fn cpu_time() -> Duration {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec for the call to fill in.
    let ok = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0;
    if ok {
        Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
    } else {
        START.get_or_init(Instant::now).elapsed()
    }
}

/// `railcal solve SESSION --out CALIB` in-process.
fn cli_solve(session: &Path, calib: &Path) -> Result<(), String> {
    let (mut out, mut err) = (Vec::new(), Vec::new());
    let code = run(
        [
            "railcal".as_ref(),
            "solve".as_ref(),
            session.as_os_str(),
            "--out".as_ref(),
            calib.as_os_str(),
        ],
        &mut Output {
            out: &mut out,
            err: &mut err,
            err_is_terminal: false,
        },
    );
    if code == 0 {
        Ok(())
    } else {
        Err(format!(
            "railcal solve exited with {code}: {}",
            String::from_utf8_lossy(&err)
        ))
    }
}

/// The least over `BATCHES` batches of the mean CPU time of a run of `f`, each batch at
/// least `REPEATS` runs and `MIN_CPU` of CPU time.
fn mean_cpu(mut f: impl FnMut() -> Result<(), String>) -> Result<Duration, String> {
    let mut least = Duration::MAX;
    for _ in 0..BATCHES {
        let start = cpu_time();
        let mut runs = 0u32;
        loop {
            f()?;
            runs += 1;
            let spent = cpu_time().saturating_sub(start);
            if runs as usize >= REPEATS && spent >= MIN_CPU {
                least = least.min(spent / runs);
                break;
            }
        }
    }
    Ok(least)
}

/// The child: measures one session file and prints
/// `start_kb peak_kb heap_kb valid_returns find_s solve_s stops_found`.
fn child(session: &Path, calib: &Path) -> Result<(), String> {
    let start_kb = status_kb("VmRSS:");
    let heap_before = HELD.load(Ordering::Relaxed);
    MOST_HELD.store(heap_before, Ordering::Relaxed);
    cli_solve(session, calib)?;
    let peak_kb = status_kb("VmHWM:");
    let heap_kb = (MOST_HELD.load(Ordering::Relaxed) - heap_before) as f64 / 1e3;
    let solve = mean_cpu(|| cli_solve(session, calib))?;
    let loaded = read_session(session).map_err(|e| e.to_string())?;
    let s = &loaded.session;
    let valid: usize = s.stops.iter().map(|st| st.valid_count()).sum();
    let radius = s.sphere_radius_mm.ok_or("no sphere radius")?;
    let opts = CalibrateOptions::default();
    let mut found = 0;
    let find = mean_cpu(|| {
        let det = pipeline::find(s, radius, &opts).map_err(|e| e.to_string())?;
        found = det.stops_found();
        Ok(())
    })?;
    println!(
        "{start_kb} {peak_kb} {heap_kb} {valid} {} {} {found}",
        find.as_secs_f64(),
        solve.as_secs_f64()
    );
    Ok(())
}

/// One row of the table.
struct Row {
    scene: String,
    stops: usize,
    rays: usize,
    file_mb: f64,
    start_mb: f64,
    peak_mb: f64,
    heap_mb: f64,
    valid: usize,
    find_s: f64,
    solve_s: f64,
    found: usize,
}

/// One case of the table: its session written to a file, before it is measured.
struct Case {
    scene: String,
    stops: usize,
    rays: usize,
    session: PathBuf,
    calib: PathBuf,
    file_mb: f64,
}

/// Simulates a case and writes its session to `dir`.
fn prepare(dir: &Path, name: &str, stops: usize, rays: usize) -> Result<Case, String> {
    let base = scenario(name).ok_or_else(|| format!("no scenario {name}"))?;
    let cfg = densified(&base, stops, rays);
    let (session, _) = simulate(&cfg, 1);
    let path: PathBuf = dir.join(format!("{name}-{stops}x{rays}.session.json"));
    write_session(&path, &session).map_err(|e| e.to_string())?;
    let file_mb = std::fs::metadata(&path).map_err(|e| e.to_string())?.len() as f64 / 1e6;
    Ok(Case {
        scene: name.to_owned(),
        stops,
        rays,
        calib: dir.join(format!("{name}-{stops}x{rays}.calib.json")),
        session: path,
        file_mb,
    })
}

/// Measures a case in a child process of its own.
fn measure(case: &Case) -> Result<Row, String> {
    let Case {
        scene: name,
        stops,
        rays,
        ..
    } = case;
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let out = Command::new(exe)
        .arg("--child")
        .arg(&case.session)
        .arg(&case.calib)
        .output()
        .map_err(|e| e.to_string())?;
    if !out.status.success() {
        return Err(format!(
            "{name} {stops}x{rays}: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let f: Vec<f64> = text
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(f64::NAN))
        .collect();
    let [start_kb, peak_kb, heap_kb, valid, find_s, solve_s, found] = f[..] else {
        return Err(format!("{name} {stops}x{rays}: child printed {text:?}"));
    };
    Ok(Row {
        scene: name.clone(),
        stops: *stops,
        rays: *rays,
        file_mb: case.file_mb,
        start_mb: start_kb / 1e3,
        peak_mb: peak_kb / 1e3,
        heap_mb: heap_kb / 1e3,
        valid: valid as usize,
        find_s,
        solve_s,
        found: found as usize,
    })
}

/// `measure` over `rounds` rounds of every case in turn, each case's times the least it
/// took in a round: the shared machine slows for spells of tens of seconds, and a round
/// robin lets every case be measured outside them, where measuring each case's batches
/// back to back would put whole cases inside one (memory is the same in every round).
fn measure_rounds(cases: &[Case], rounds: usize) -> Vec<Result<Row, String>> {
    let mut rows: Vec<Result<Row, String>> = cases.iter().map(measure).collect();
    for round in 1..rounds {
        eprintln!("find_scaling: round {} of {rounds}", round + 1);
        for (row, case) in rows.iter_mut().zip(cases) {
            if let (Ok(best), Ok(again)) = (row.as_mut(), measure(case)) {
                best.find_s = best.find_s.min(again.find_s);
                best.solve_s = best.solve_s.min(again.solve_s);
            }
        }
    }
    rows
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let [flag, session, calib] = &args[..]
        && flag == "--child"
    {
        if let Err(e) = child(Path::new(session), Path::new(calib)) {
            eprintln!("{e}");
            std::process::exit(1);
        }
        return;
    }
    let quick = args.iter().any(|a| a == "--quick");
    let rounds = args
        .iter()
        .position(|a| a == "--rounds")
        .and_then(|i| args.get(i + 1))
        .and_then(|r| r.parse::<usize>().ok())
        .unwrap_or(ROUNDS)
        .max(1);
    let dir = match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => {
            eprintln!("find_scaling: no temporary directory: {e}");
            std::process::exit(1);
        }
    };
    let mut cases = Vec::new();
    for name in SCENES {
        for &stops in STOPS.iter().filter(|&&s| !quick || s <= 300) {
            for &rays in RAYS {
                match prepare(dir.path(), name, stops, rays) {
                    Ok(c) => cases.push(c),
                    Err(e) => println!("| {name} | {stops} x {rays} | failed: {e} |"),
                }
            }
        }
    }
    eprintln!(
        "find_scaling: {} cases written, round 1 of {rounds}",
        cases.len()
    );
    println!(
        "| scene | stops x rays | file | valid returns | stops found | find | find per return | \
         whole solve | peak memory (start) | peak / file | (peak − start) / file | peak heap / file |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut rows: Vec<Row> = Vec::new();
    for (row, case) in measure_rounds(&cases, rounds).into_iter().zip(&cases) {
        match row {
            Ok(r) => {
                let ns = ns_per_return(&r);
                println!(
                    "| {} | {} x {} | {:.1} MB | {} | {} | {:.1} ms | {ns:.0} ns | \
                     {:.0} ms | {:.0} MB ({:.0} MB) | {:.2} | {:.2} | {:.2} |",
                    r.scene,
                    r.stops,
                    r.rays,
                    r.file_mb,
                    r.valid,
                    r.found,
                    r.find_s * 1e3,
                    r.solve_s * 1e3,
                    r.peak_mb,
                    r.start_mb,
                    r.peak_mb / r.file_mb,
                    (r.peak_mb - r.start_mb) / r.file_mb,
                    r.heap_mb / r.file_mb,
                );
                rows.push(r);
            }
            Err(e) => println!(
                "| {} | {} x {} | failed: {e} |",
                case.scene, case.stops, case.rays
            ),
        }
    }
    summary(&rows);
}

fn ns_per_return(r: &Row) -> f64 {
    r.find_s * 1e9 / r.valid.max(1) as f64
}

/// The figures issue 10's targets are about: the spread of the time per return, the
/// slowest whole solve at 300 and 1200 stops of 2000 rays, and the memory against the file.
fn summary(rows: &[Row]) {
    let range = |v: &mut dyn Iterator<Item = f64>| {
        v.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        })
    };
    let (lo, hi) = range(&mut rows.iter().map(ns_per_return));
    println!();
    println!(
        "find per valid return: {lo:.0} to {hi:.0} ns ({:.2}x)",
        hi / lo
    );
    for stops in [300, 1200] {
        let slowest = rows
            .iter()
            .filter(|r| r.stops == stops && r.rays == 2000)
            .max_by(|a, b| a.solve_s.total_cmp(&b.solve_s));
        if let Some(r) = slowest {
            println!(
                "slowest whole solve at {stops} x 2000: {:.0} ms ({})",
                r.solve_s * 1e3,
                r.scene
            );
        }
    }
    let (hlo, hhi) = range(&mut rows.iter().map(|r| r.heap_mb / r.file_mb));
    println!("every file: peak heap / file {hlo:.2} to {hhi:.2}");
    for (what, big) in [("files of 10 MB and more", true), ("smaller files", false)] {
        let mut of = rows.iter().filter(|r| (r.file_mb >= 10.0) == big);
        let (plo, phi) = range(&mut of.clone().map(|r| r.peak_mb / r.file_mb));
        let (alo, ahi) = range(&mut of.by_ref().map(|r| (r.peak_mb - r.start_mb) / r.file_mb));
        if plo.is_finite() {
            println!(
                "{what}: peak / file {plo:.2} to {phi:.2}, (peak − start) / file {alo:.2} to {ahi:.2}"
            );
        }
    }
}
