//! Frame CPU time of the workbench itself, stepped headless in an egui_kittest harness
//! (the UI pass and the tessellation of its shapes, no GPU): every panel with a 2000-point live scan, 35 stops and
//! a ~100k-point 3D cloud; then frames drawn while the big case (300 stops × 2000 rays) is
//! found and solved on the worker threads. Prints median, 95th percentile and worst.
//!
//! `cargo bench --bench ui_frames`

use std::sync::Arc;
use std::time::{Duration, Instant};

use egui_kittest::Harness;
use railcal::device::source::{Revolution, no_waker};
use railcal::model::Scan;
use railcal::sim;
use railcal::ui::document::Document;
use railcal::ui::settings::Settings;
use railcal::ui::{Tab, Workbench};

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
    h.state_mut().selected_stop = Some(17);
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
    for tab in Tab::ALL {
        h.state_mut().tab = tab;
        time_frames(&mut h, 5);
        let extra = if tab == Tab::View3d {
            format!(
                " ({} points in the 3D view)",
                h.state().view3d.point_count()
            )
        } else {
            String::new()
        };
        let (med, p95, max) = stats(time_frames(&mut h, 60));
        println!(
            "  {:<10} median {med:6.2} ms  p95 {p95:6.2} ms  max {max:6.2} ms{extra}",
            tab.title()
        );
    }

    // The big case: frames keep coming while the worker threads find and solve it.
    let big = sim::scenario("big").expect("big scenario");
    let (session, _) = sim::simulate(&big, 7);
    h.state_mut().tab = Tab::Solve;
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
    match h.state().analysis.joint.as_ref() {
        Some(r) => println!(
            "  big-case joint solution: {} stops, E = {:.4} mm",
            r.solution.stops_used, r.solution.mean_abs_residual_mm
        ),
        None => println!(
            "  big case: no solution ({:?})",
            h.state().analysis.find_error
        ),
    }
}
