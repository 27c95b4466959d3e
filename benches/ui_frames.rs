//! Frame CPU time of the workbench itself, stepped headless in an egui_kittest harness
//! (the UI pass and the tessellation of its shapes, no GPU): every panel with a 2000-point live scan, 35 stops and
//! a ~100k-point 3D cloud; then frames drawn while the big case (300 stops × 2000 rays) is
//! found and solved on the worker threads; then a 1200 × 2000 session opened from its
//! file, searched and solved, with the UI thread's own CPU time per frame (what the UI
//! pass costs, whatever the workers take from the two cores). Prints median, 95th
//! percentile and worst.
//!
//! `cargo bench --bench ui_frames`

use std::sync::Arc;
use std::time::{Duration, Instant};

use egui_kittest::Harness;
use railcal::device::source::{Revolution, no_waker};
use railcal::model::Scan;
use railcal::sim;
use railcal::ui::Workbench;
use railcal::ui::document::Document;
use railcal::ui::scene::SceneView;
use railcal::ui::settings::Settings;
use railcal::ui::solve::SolvePanel;
use railcal::ui::stops::StopsPanel;

fn harness(app: Workbench) -> Harness<'static, Workbench> {
    Harness::builder()
        .with_size([1600.0, 1000.0])
        .with_accessibility_check(false)
        .build_ui_state(|ui, app: &mut Workbench| app.show(ui), app)
}

fn stats(mut ms: Vec<f64>) -> (f64, f64, f64) {
    ms.sort_by(f64::total_cmp);
    let q = |p: f64| ms[((ms.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.95), ms[ms.len() - 1])
}

/// One frame as the app pays for it: the UI pass plus tessellating its shapes into
/// triangles (what eframe hands to the GPU); ms.
fn frame_ms(h: &mut Harness<'_, Workbench>) -> f64 {
    let t = Instant::now();
    h.step();
    let out = h.output().clone();
    let primitives = h.ctx.tessellate(out.shapes, out.pixels_per_point);
    std::hint::black_box(primitives);
    t.elapsed().as_secs_f64() * 1e3
}

/// CPU time of the calling thread, s (Linux: `CLOCK_THREAD_CPUTIME_ID`).
#[cfg(target_os = "linux")]
fn thread_cpu_s() -> f64 {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    unsafe extern "C" {
        fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer; glibc is linked.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &raw mut ts) };
    if rc == 0 {
        ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
    } else {
        f64::NAN
    }
}

/// One frame: (UI thread CPU ms, wall ms).
fn frame_cpu_ms(h: &mut Harness<'_, Workbench>) -> (f64, f64) {
    let c0 = thread_cpu_s();
    let wall = frame_ms(h);
    ((thread_cpu_s() - c0) * 1e3, wall)
}

/// The joint solution the workbench ended with, or why there is none.
fn print_solution(app: &Workbench, case: &str) {
    match app.analysis.joint.as_ref() {
        Some(r) => println!(
            "  {case}: joint solution from {} stops, E = {:.4} mm",
            r.solution.stops_used, r.solution.mean_abs_residual_mm
        ),
        None => println!(
            "  {case}: no solution ({:?}; {:?})",
            app.analysis.find_error,
            app.last_status().map(|s| &s.text)
        ),
    }
}

fn time_frames(h: &mut Harness<'_, Workbench>, n: usize) -> Vec<f64> {
    (0..n).map(|_| frame_ms(h)).collect()
}

fn wait_idle(h: &mut Harness<'_, Workbench>) {
    let start = Instant::now();
    while h.state().is_busy() && start.elapsed() < Duration::from_secs(60) {
        h.step();
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// A 2000-ray revolution (0.18° step) of a room with the ball in it.
fn live_revolution(seq: u64) -> Arc<Revolution> {
    let cfg = sim::scenario("big").expect("big scenario");
    let (session, _) = sim::simulate(&cfg, seq);
    let scan: Scan = session.stops[150].scans[0].clone();
    Arc::new(Revolution {
        scan,
        received: Instant::now(),
        seq,
    })
}

fn main() {
    // 35 stops × 8 revolutions × ~380 valid returns ≈ 100k points in the 3D cloud.
    let mut cfg = sim::scenario("paper-like").expect("scenario");
    cfg.revolutions_per_stop = 8;
    let (session, _) = sim::simulate(&cfg, 1);
    let settings = Settings::default();
    let mut app = Workbench::new(settings.clone(), None, no_waker());
    app.set_document(Document::new(session, None, Vec::new()));
    let mut h = harness(app);
    wait_idle(&mut h);
    for seq in 0..8 {
        let rev = live_revolution(seq);
        let s = settings.clone();
        h.state_mut().live.push(rev, &s);
    }
    if let Some(stops) = h.state_mut().panel_mut::<StopsPanel>() {
        stops.selected = Some(17);
    }
    println!("workbench frame CPU time (headless egui_kittest step, 1600×1000)");
    println!(
        "live scan {} rays × {} revolutions shown, {} stops",
        h.state()
            .live
            .history
            .back()
            .map_or(0, |r| r.scan.range_mm.len()),
        h.state().live.history.len(),
        h.state().doc.as_ref().map_or(0, |d| d.session.stops.len())
    );
    for id in h.state().panels.ids() {
        h.state_mut().show_panel(id);
        time_frames(&mut h, 5);
        let extra = if id == SceneView::ID {
            format!(
                " ({} points in the 3D view)",
                h.state()
                    .panel::<SceneView>()
                    .map_or(0, SceneView::point_count)
            )
        } else {
            String::new()
        };
        let (med, p95, max) = stats(time_frames(&mut h, 60));
        println!(
            "  {:<10} median {med:6.2} ms  p95 {p95:6.2} ms  max {max:6.2} ms{extra}",
            h.state().panels.title(id).unwrap_or_default()
        );
    }

    // The big case: frames keep coming while the worker threads find and solve it.
    let big = sim::scenario("big").expect("big scenario");
    let (session, _) = sim::simulate(&big, 7);
    h.state_mut().show_panel(SolvePanel::ID);
    let t0 = Instant::now();
    h.state_mut()
        .set_document(Document::new(session, None, Vec::new()));
    let mut frames = Vec::new();
    while h.state().is_busy() && t0.elapsed() < Duration::from_secs(120) {
        frames.push(frame_ms(&mut h));
    }
    let busy_s = t0.elapsed().as_secs_f64();
    let (med, p95, max) = stats(frames.clone());
    println!(
        "big case (300 stops × 2000 rays) found and solved in {busy_s:.2} s on the workers while the UI drew {} frames: median {med:.2} ms, p95 {p95:.2} ms, max {max:.2} ms",
        frames.len()
    );
    print_solution(h.state(), "big case");

    huge_case(&mut h);
}

/// A 1200-stop × 2000-ray session opened from its file, searched and solved while the UI
/// draws: the UI thread's CPU per frame, and its wall time.
fn huge_case(h: &mut Harness<'_, Workbench>) {
    let mut cfg = sim::scenario("big").expect("big scenario");
    let first = cfg.rail_mm.first().copied().unwrap_or(0.0);
    // The big case's span, four times as densely.
    cfg.rail_mm = (0..1200).map(|i| first + 0.15 * f64::from(i)).collect();
    let (session, _) = sim::simulate(&cfg, 11);
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("huge.session.json");
    railcal::files::write_session(&path, &session).expect("write the huge session");
    let bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
    drop(session);
    h.state_mut().show_panel(SolvePanel::ID);
    let t0 = Instant::now();
    h.state_mut().open_path(&path);
    let mut cpu = Vec::new();
    let mut wall = Vec::new();
    let mut opened_s = None;
    while (h
        .state()
        .doc
        .as_ref()
        .is_none_or(|d| d.session.stops.len() != 1200)
        || h.state().is_busy())
        && t0.elapsed() < Duration::from_secs(300)
    {
        let (c, w) = frame_cpu_ms(h);
        cpu.push(c);
        wall.push(w);
        if opened_s.is_none()
            && h.state()
                .doc
                .as_ref()
                .is_some_and(|d| d.session.stops.len() == 1200)
        {
            opened_s = Some(t0.elapsed().as_secs_f64());
        }
    }
    let busy_s = t0.elapsed().as_secs_f64();
    let over = wall.iter().filter(|w| **w > 1e3 / 60.0).count();
    let (cmed, cp95, cmax) = stats(cpu);
    let (wmed, wp95, wmax) = stats(wall.clone());
    println!(
        "huge case (1200 stops × 2000 rays, {:.0} MB file): opened in {:.2} s, found and solved by {busy_s:.2} s, {} frames drawn meanwhile",
        bytes as f64 / 1e6,
        opened_s.unwrap_or(f64::NAN),
        wall.len()
    );
    println!("  UI thread CPU per frame: median {cmed:.2} ms, p95 {cp95:.2} ms, max {cmax:.2} ms");
    println!(
        "  wall per frame: median {wmed:.2} ms, p95 {wp95:.2} ms, max {wmax:.2} ms; {over} of {} frames over 16.7 ms",
        wall.len()
    );
    print_solution(h.state(), "huge case");
}
