//! One frame of the 3D view with a 100k-point cloud: `Context::run_ui` (input, camera,
//! projection, depth sort, mesh) plus tessellation, the CPU work eframe does per frame
//! before the GPU upload. The pointer hovers the view, so the hover search runs too.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use egui::{Color32, Event, Pos2, RawInput, Rect, vec2};
use railcal::ui::colormap::{diverging, viridis};
use railcal::ui::view3d::{CloudLayer, Scene3d, SphereOverlay, View3d};
use rand::{Rng, SeedableRng};

const POINTS: usize = 100_000;
const SPHERE_POINTS: usize = 1_200;
const SCREEN: egui::Vec2 = vec2(1280.0, 800.0);

/// A room-sized scene cloud and a residual-coloured sphere cap, like an assembled session.
fn layers() -> Vec<CloudLayer> {
    let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(1);
    let scene: Vec<[f32; 3]> = (0..POINTS)
        .map(|_| {
            [
                rng.random_range(-2000.0..2000.0),
                rng.random_range(0.0..4000.0),
                rng.random_range(-100.0..100.0),
            ]
        })
        .collect();
    let scene_colors = scene.iter().map(|p| viridis(p[1] / 4000.0)).collect();
    let sphere: Vec<[f32; 3]> = (0..SPHERE_POINTS)
        .map(|_| {
            let (lon, lat): (f32, f32) = (rng.random_range(-1.2..1.2), rng.random_range(-1.0..1.0));
            let r = 114.0 + rng.random_range(-1.0..1.0);
            [
                40.0 + r * lat.cos() * lon.sin(),
                498.0 - r * lat.cos() * lon.cos(),
                r * lat.sin(),
            ]
        })
        .collect();
    let sphere_colors = (0..SPHERE_POINTS)
        .map(|_| diverging(rng.random_range(-1.0..1.0)))
        .collect();
    vec![
        CloudLayer::new("scene", scene, scene_colors),
        CloudLayer::new("sphere points", sphere, sphere_colors),
    ]
}

struct Bench {
    ctx: egui::Context,
    view: View3d,
    layers: Vec<CloudLayer>,
    spheres: Vec<SphereOverlay>,
    frame: u64,
}

impl Bench {
    fn new() -> Self {
        Self {
            ctx: egui::Context::default(),
            view: View3d::new(),
            layers: layers(),
            spheres: vec![SphereOverlay {
                center_mm: [40.0, 498.0, 0.0],
                radius_mm: 114.0,
                color: Color32::YELLOW,
            }],
            frame: 0,
        }
    }

    /// One frame; returns the number of vertices tessellated.
    fn frame(&mut self) -> usize {
        self.frame += 1;
        let input = RawInput {
            screen_rect: Some(Rect::from_min_size(Pos2::ZERO, SCREEN)),
            time: Some(self.frame as f64 / 60.0),
            events: vec![Event::PointerMoved(Pos2::new(
                640.0 + (self.frame % 7) as f32,
                400.0,
            ))],
            ..RawInput::default()
        };
        // Turn a little each frame, as while orbiting.
        self.view.yaw_rad += 0.01;
        let (view, layers, spheres) = (&mut self.view, &self.layers, &self.spheres);
        let output = self.ctx.run_ui(input, |ui| {
            egui::CentralPanel::default().show(ui, |ui| {
                let scene = Scene3d {
                    layers,
                    spheres,
                    polygons: &[],
                };
                black_box(view.show(ui, &scene).hovered);
            });
        });
        let primitives = self.ctx.tessellate(output.shapes, output.pixels_per_point);
        primitives
            .iter()
            .map(|p| match &p.primitive {
                egui::epaint::Primitive::Mesh(mesh) => mesh.vertices.len(),
                egui::epaint::Primitive::Callback(_) => 0,
            })
            .sum()
    }
}

fn view3d(c: &mut Criterion) {
    let mut bench = Bench::new();
    // Warm up, then a plain wall-clock figure alongside criterion's.
    for _ in 0..10 {
        bench.frame();
    }
    let frames = 100;
    let start = Instant::now();
    let mut vertices = 0;
    for _ in 0..frames {
        vertices = bench.frame();
    }
    let ms = start.elapsed().as_secs_f64() * 1e3 / f64::from(frames);
    println!(
        "view3d: {ms:.2} ms per frame (run_ui + tessellate), {} + {SPHERE_POINTS} points, {vertices} vertices",
        POINTS
    );

    let mut group = c.benchmark_group("view3d");
    group.measurement_time(Duration::from_secs(5));
    group.bench_function("frame_100k_points", |b| b.iter(|| black_box(bench.frame())));
    bench.view.depth_sort = false;
    group.bench_function("frame_100k_points_unsorted", |b| {
        b.iter(|| black_box(bench.frame()))
    });
    group.finish();
}

criterion_group!(benches, view3d);
criterion_main!(benches);
