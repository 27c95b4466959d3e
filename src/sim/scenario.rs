//! Named scenarios: ready-made [`SimConfig`]s for tests, benchmarks and `railcal simulate`.
//!
//! The rail is vertical in these scenes: "up" is the true rail direction v, floors are
//! perpendicular to it, walls, box sides and poles parallel to it. Walls are given by a
//! point (x, y, 0) of frame 0 and a horizontal normal that is then made orthogonal to up.
//! The sphere centre's z is chosen so that the stops straddle it: at the middle stop (of
//! rail position d_mid) the scan plane passes `offset` mm below the centre,
//! c_z = offset + d_mid·v_z.

use nalgebra::Vector3;

use crate::model::RailToward;
use crate::sim::SimConfig;
use crate::sim::box_scene::BoxOnTable;
use crate::sim::lidar::LidarModel;
use crate::sim::rail::RailError;
use crate::sim::scene::{BoxShape, CylinderShape, MovingCylinder, PlaneShape, Scene, SphereShape};
use crate::solver::noise::RangeNoise;

/// The named scenarios: (name, one-line description).
pub const SCENARIOS: &[(&str, &str)] = &[
    (
        "paper-like",
        "the paper's setup: r_B = 114 mm at ~500 mm, 35 stops x 5 mm, v = (0.0640, -0.0778, 0.9949), two walls",
    ),
    (
        "cluttered",
        "floor 250 mm below, two walls, a box, a 30 mm pole partly occluding the sphere, dropout 1 %",
    ),
    (
        "distractor",
        "a 75 mm pole (sphere-like circles, constant radius) beside the sphere, plus a floor",
    ),
    (
        "one-sided",
        "19 stops all on one side of the sphere centre (radius weakly determined when free)",
    ),
    (
        "tilted",
        "a 22 degree mounting error between the rail and the scan-plane normal, floor 400 mm below",
    ),
    ("minus-z", "paper-like mirrored: rail_toward -z, v_z < 0"),
    (
        "faults",
        "outliers 1 %, mixed pixels at silhouettes, +1 mm range bias, 3 revolutions per stop, shuffled and revisited rail positions",
    ),
    (
        "wrong-label",
        "paper-like with a 116.5 mm ball whose file says 114 mm",
    ),
    (
        "big",
        "performance case: 300 stops x 2000 rays (0.18 degree step), paper-like geometry (~11 MB session)",
    ),
    (
        "noise-free",
        "paper-like with a perfect lidar: no noise, quantisation or dropout",
    ),
    (
        "near-outliers",
        "paper-like with 3 % outliers within +-25 mm of the true range (they reach the sphere's residual band: for robust losses)",
    ),
    (
        "rail-scale",
        "paper-like on a rail whose steps/mm are 1 % off: the lidar really travels 1.01 mm per reported mm",
    ),
    (
        "bowed-rail",
        "paper-like on a rail bowed 1 mm sideways at mid travel (parabolic, along the lidar's x axis)",
    ),
    (
        "range-bias",
        "paper-like with a lidar that reads every range 2 mm long",
    ),
    (
        "room-pole",
        "paper-like in a closed 4 x 4.5 m room (four walls, floor) with a 25 mm pole 2.3 m off",
    ),
    (
        "poles-legs",
        "paper-like in a room with four poles (r 25-90 mm) and a table's four 20 mm legs",
    ),
    (
        "second-ball",
        "paper-like with a second ball of radius 90 mm 700 mm away",
    ),
    (
        "walking-legs",
        "paper-like with a person's legs (two 60 mm cylinders) walking past between stops",
    ),
    (
        "wall-behind",
        "paper-like with a wall 25 mm behind the ball's back",
    ),
    (
        "box-validation",
        "the paper's section 2.2: a 300x200x220 mm box on a table, vertical scan plane, 500 stops x 1 mm, no sphere",
    ),
];

/// The configuration of a named scenario (see [`SCENARIOS`]), or `None` for an unknown
/// name.
pub fn scenario(name: &str) -> Option<SimConfig> {
    let cfg = match name {
        "paper-like" => paper_like(),
        "cluttered" => cluttered(),
        "distractor" => distractor(),
        "one-sided" => one_sided(),
        "tilted" => tilted(),
        "minus-z" => minus_z(),
        "faults" => faults(),
        "wrong-label" => wrong_label(),
        "big" => big(),
        "noise-free" => noise_free(),
        "near-outliers" => near_outliers(),
        "rail-scale" => rail_scale(),
        "bowed-rail" => bowed_rail(),
        "range-bias" => range_bias(),
        "box-validation" => box_validation(),
        "room-pole" => room_pole(),
        "poles-legs" => poles_legs(),
        "second-ball" => second_ball(),
        "walking-legs" => walking_legs(),
        "wall-behind" => wall_behind(),
        _ => return None,
    };
    Some(cfg)
}

/// `cfg` captured more densely or sparsely: `stops` stops evenly over the same rail span
/// (first to last rail position of `cfg`, in order) and `rays` beams per revolution, with
/// a beam footprint of 0.3 angular steps as in the "big" scenario. For scaling
/// benchmarks: the scene and the lidar's noise are unchanged.
pub fn densified(cfg: &SimConfig, stops: usize, rays: usize) -> SimConfig {
    let lo = cfg.rail_mm.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = cfg
        .rail_mm
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let step_mm = if stops > 1 {
        (hi - lo) / (stops - 1) as f64
    } else {
        0.0
    };
    let angle_step_deg = 360.0 / rays.max(1) as f64;
    SimConfig {
        name: format!("{} {stops}x{rays}", cfg.name),
        rail_mm: (0..stops).map(|k| lo + k as f64 * step_mm).collect(),
        lidar: LidarModel {
            angle_step_deg,
            beam_half_angle_deg: 0.3 * angle_step_deg,
            ..cfg.lidar.clone()
        },
        ..cfg.clone()
    }
}

/// The paper's result (Table 1, v_20), normalised.
pub const PAPER_DIRECTION: [f64; 3] = [0.0640, -0.0778, 0.9949];

fn normalized(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

fn vec3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn arr(v: Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// A vertical wall through (x, y, 0) with horizontal normal `normal_xy` (made ⟂ up).
fn wall(name: &str, point_xy: [f64; 2], normal_xy: [f64; 2], up: [f64; 3]) -> PlaneShape {
    let up = vec3(up);
    let n = Vector3::new(normal_xy[0], normal_xy[1], 0.0);
    let n = (n - up * up.dot(&n)).normalize();
    let p = Vector3::new(point_xy[0], point_xy[1], 0.0);
    PlaneShape {
        name: name.to_owned(),
        normal: arr(n),
        offset_mm: n.dot(&p),
        bounds: None,
        reflectivity: 0.75,
    }
}

/// A floor `below_mm` below the lidar origin of stop 0, perpendicular to up.
fn floor(below_mm: f64, up: [f64; 3]) -> PlaneShape {
    PlaneShape {
        name: "floor".to_owned(),
        normal: up,
        offset_mm: -below_mm,
        bounds: None,
        reflectivity: 0.5,
    }
}

/// A vertical pole of radius r standing on a floor `below_mm` below, `height_mm` tall.
fn pole(
    name: &str,
    xy: [f64; 2],
    radius_mm: f64,
    below_mm: f64,
    height_mm: f64,
    up: [f64; 3],
) -> CylinderShape {
    let u = vec3(up);
    let base = Vector3::new(xy[0], xy[1], 0.0) - u * below_mm;
    CylinderShape {
        name: name.to_owned(),
        base_mm: arr(base),
        axis: up,
        radius_mm,
        height_mm: Some(height_mm),
        reflectivity: 0.85,
    }
}

fn sphere(
    center_xy: [f64; 2],
    z_offset_mm: f64,
    d_mid_mm: f64,
    v: [f64; 3],
    radius_mm: f64,
) -> SphereShape {
    SphereShape {
        center_mm: [center_xy[0], center_xy[1], z_offset_mm + d_mid_mm * v[2]],
        radius_mm,
        reflectivity: 0.75,
    }
}

fn rail(n: usize, step_mm: f64) -> Vec<f64> {
    (0..n).map(|k| k as f64 * step_mm).collect()
}

fn delta2(dropout_prob: f64) -> LidarModel {
    LidarModel {
        noise: RangeNoise {
            sigma_mm: 0.8,
            grazing_floor: 0.2,
            quantisation_mm: 0.25,
        },
        dropout_prob,
        ..LidarModel::default()
    }
}

fn paper_like() -> SimConfig {
    let v = normalized(PAPER_DIRECTION);
    SimConfig {
        name: "paper-like".to_owned(),
        notes: "r_B = 114 mm, 35 stops x 5 mm, centre ~500 mm, sigma 0.8 mm, q 0.25 mm, two walls"
            .to_owned(),
        scene: Scene {
            sphere: Some(sphere([40.0, 498.0], 2.0, 85.0, v, 114.0)),
            planes: vec![
                wall("wall y=1600", [0.0, 1600.0], [0.0, -1.0], v),
                wall("wall x=-1200", [-1200.0, 0.0], [1.0, 0.0], v),
            ],
            ..Scene::default()
        },
        file_sphere_radius_mm: None,
        direction: v,
        rail_toward: RailToward::PlusZ,
        rail_mm: rail(35, 5.0),
        revolutions_per_stop: 1,
        lidar: delta2(0.005),
        rail_error: RailError::default(),
    }
}

fn cluttered() -> SimConfig {
    let v = normalized([-0.045, 0.030, 1.0]);
    SimConfig {
        name: "cluttered".to_owned(),
        notes: "floor 250 mm below, two walls, a box, a 30 mm pole partly occluding the sphere, dropout 1 %".to_owned(),
        scene: Scene {
            sphere: Some(sphere([-50.0, 620.0], -3.0, 85.0, v, 114.0)),
            planes: vec![
                floor(250.0, v),
                wall("wall y=1500", [0.0, 1500.0], [0.0, -1.0], v),
                wall("wall x=-1100", [-1100.0, 0.0], [1.0, 0.0], v),
            ],
            boxes: vec![BoxShape {
                name: "box".to_owned(),
                center_mm: arr(Vector3::new(350.0, 900.0, 0.0) + vec3(v) * 250.0),
                up: v,
                axis: [1.0, 0.3, 0.0],
                half_mm: [200.0, 120.0, 500.0],
                reflectivity: 0.65,
            }],
            cylinders: vec![pole("pole r=30", [-120.0, 410.0], 30.0, 250.0, 1500.0, v)],
            ..Scene::default()
        },
        file_sphere_radius_mm: None,
        direction: v,
        rail_toward: RailToward::PlusZ,
        rail_mm: rail(35, 5.0),
        revolutions_per_stop: 1,
        lidar: delta2(0.01),
        rail_error: RailError::default(),
    }
}

fn distractor() -> SimConfig {
    let v = normalized([0.030, 0.050, 1.0]);
    SimConfig {
        name: "distractor".to_owned(),
        notes:
            "a 75 mm pole beside the sphere (circles of constant radius <= r_B), floor 300 mm below"
                .to_owned(),
        scene: Scene {
            sphere: Some(sphere([60.0, 560.0], 1.5, 85.0, v, 114.0)),
            planes: vec![
                floor(300.0, v),
                wall("wall y=1600", [0.0, 1600.0], [0.0, -1.0], v),
                wall("wall x=-1200", [-1200.0, 0.0], [1.0, 0.0], v),
            ],
            cylinders: vec![pole("pole r=75", [-230.0, 520.0], 75.0, 300.0, 2000.0, v)],
            ..Scene::default()
        },
        file_sphere_radius_mm: None,
        direction: v,
        rail_toward: RailToward::PlusZ,
        rail_mm: rail(35, 5.0),
        revolutions_per_stop: 1,
        lidar: delta2(0.005),
        rail_error: RailError::default(),
    }
}

fn one_sided() -> SimConfig {
    let v = normalized(PAPER_DIRECTION);
    SimConfig {
        name: "one-sided".to_owned(),
        notes: "19 stops x 5 mm, all below the sphere centre (h_k from 97.5 to 8 mm)".to_owned(),
        scene: Scene {
            sphere: Some(sphere([40.0, 498.0], 8.0, 90.0, v, 114.0)),
            ..paper_like().scene
        },
        rail_mm: rail(19, 5.0),
        ..paper_like()
    }
}

fn tilted() -> SimConfig {
    let (tilt, azimuth) = (22f64.to_radians(), 40f64.to_radians());
    let v = [
        tilt.sin() * azimuth.cos(),
        tilt.sin() * azimuth.sin(),
        tilt.cos(),
    ];
    SimConfig {
        name: "tilted".to_owned(),
        notes: "22 degree mounting error (azimuth 40 degrees), floor 400 mm below".to_owned(),
        scene: Scene {
            sphere: Some(sphere([40.0, 498.0], 2.0, 85.0, v, 114.0)),
            planes: vec![
                floor(400.0, v),
                wall("wall y=1600", [0.0, 1600.0], [0.0, -1.0], v),
                wall("wall x=-1200", [-1200.0, 0.0], [1.0, 0.0], v),
            ],
            ..Scene::default()
        },
        direction: v,
        ..paper_like()
    }
}

fn minus_z() -> SimConfig {
    let p = normalized(PAPER_DIRECTION);
    let v = [p[0], p[1], -p[2]];
    SimConfig {
        name: "minus-z".to_owned(),
        notes: "paper-like mirrored through the scan plane: rail_toward -z".to_owned(),
        scene: Scene {
            sphere: Some(SphereShape {
                center_mm: [40.0, 498.0, -(2.0 + 85.0 * p[2])],
                radius_mm: 114.0,
                reflectivity: 0.75,
            }),
            planes: vec![
                wall("wall y=1600", [0.0, 1600.0], [0.0, -1.0], v),
                wall("wall x=-1200", [-1200.0, 0.0], [1.0, 0.0], v),
            ],
            ..Scene::default()
        },
        direction: v,
        rail_toward: RailToward::MinusZ,
        ..paper_like()
    }
}

fn faults() -> SimConfig {
    let v = normalized(PAPER_DIRECTION);
    // The 35 paper positions in a fixed scrambled order (k ↦ 13k mod 35 is a permutation,
    // starting at 0), then two positions revisited.
    let mut rail_mm: Vec<f64> = (0..35).map(|k| ((13 * k) % 35) as f64 * 5.0).collect();
    rail_mm.extend([85.0, 0.0]);
    SimConfig {
        name: "faults".to_owned(),
        notes: "outliers 1 %, mixed pixels (p 0.5) at silhouettes, +1 mm range bias, 3 revolutions per stop, shuffled and revisited rail positions".to_owned(),
        scene: Scene {
            planes: vec![
                floor(300.0, v),
                wall("wall y=1600", [0.0, 1600.0], [0.0, -1.0], v),
                wall("wall x=-1200", [-1200.0, 0.0], [1.0, 0.0], v),
            ],
            ..paper_like().scene
        },
        rail_mm,
        revolutions_per_stop: 3,
        lidar: LidarModel { outlier_prob: 0.01, mixed_pixel_prob: 0.5, range_bias_mm: 1.0, ..delta2(0.005) },
        ..paper_like()
    }
}

fn wrong_label() -> SimConfig {
    let v = normalized(PAPER_DIRECTION);
    SimConfig {
        name: "wrong-label".to_owned(),
        notes: "true radius 116.5 mm, file says 114 mm".to_owned(),
        scene: Scene {
            sphere: Some(sphere([40.0, 498.0], 2.0, 85.0, v, 116.5)),
            ..paper_like().scene
        },
        file_sphere_radius_mm: Some(114.0),
        ..paper_like()
    }
}

fn big() -> SimConfig {
    let v = normalized(PAPER_DIRECTION);
    SimConfig {
        name: "big".to_owned(),
        notes:
            "300 stops x 0.6 mm, 2000 rays per revolution (0.18 degree step), paper-like geometry"
                .to_owned(),
        scene: Scene {
            sphere: Some(sphere([40.0, 498.0], 2.0, 90.0, v, 114.0)),
            ..paper_like().scene
        },
        rail_mm: rail(300, 0.6),
        lidar: LidarModel {
            angle_step_deg: 0.18,
            beam_half_angle_deg: 0.3 * 0.18,
            ..delta2(0.005)
        },
        ..paper_like()
    }
}

fn noise_free() -> SimConfig {
    SimConfig {
        name: "noise-free".to_owned(),
        notes: "paper-like with a perfect lidar: no noise, quantisation or dropout".to_owned(),
        ..paper_like().noise_free()
    }
}

fn near_outliers() -> SimConfig {
    SimConfig {
        name: "near-outliers".to_owned(),
        notes: "paper-like with 3 % outliers uniform within +-25 mm of the true range".to_owned(),
        lidar: LidarModel {
            outlier_prob: 0.03,
            outlier_spread_mm: Some(25.0),
            ..delta2(0.005)
        },
        ..paper_like()
    }
}

fn rail_scale() -> SimConfig {
    SimConfig {
        name: "rail-scale".to_owned(),
        notes: "paper-like, true travel 1.01 x the reported rail_mm (steps/mm 1 % off)".to_owned(),
        rail_error: RailError {
            travel_scale: 1.01,
            ..RailError::default()
        },
        ..paper_like()
    }
}

fn bowed_rail() -> SimConfig {
    SimConfig {
        name: "bowed-rail".to_owned(),
        notes: "paper-like, the lidar origin bowed 1 mm along x (perpendicular to v) at mid travel"
            .to_owned(),
        rail_error: RailError {
            bow_mm: 1.0,
            ..RailError::default()
        },
        ..paper_like()
    }
}

fn range_bias() -> SimConfig {
    SimConfig {
        name: "range-bias".to_owned(),
        notes: "paper-like, every range reads 2 mm long".to_owned(),
        lidar: LidarModel {
            range_bias_mm: 2.0,
            ..delta2(0.005)
        },
        ..paper_like()
    }
}

/// The four walls and the floor of a room around the lidar: x from −1200 to 2800 mm, y
/// from −1900 to 2600 mm, the floor 400 mm below.
fn room(up: [f64; 3]) -> Vec<PlaneShape> {
    vec![
        floor(400.0, up),
        wall("wall y=2600", [0.0, 2600.0], [0.0, -1.0], up),
        wall("wall y=-1900", [0.0, -1900.0], [0.0, 1.0], up),
        wall("wall x=-1200", [-1200.0, 0.0], [1.0, 0.0], up),
        wall("wall x=2800", [2800.0, 0.0], [-1.0, 0.0], up),
    ]
}

/// The issue-10 profile case: a closed room, and a thin pole (radius 25 mm: circles of
/// 8 returns at 2000 rays, at every stop) 2.3 m from the lidar.
fn room_pole() -> SimConfig {
    let v = normalized(PAPER_DIRECTION);
    SimConfig {
        name: "room-pole".to_owned(),
        notes:
            "closed 4 x 4.5 m room, floor 400 mm below, a 25 mm pole at (1800, -1500) mm, 2.3 m off"
                .to_owned(),
        scene: Scene {
            planes: room(v),
            cylinders: vec![pole("pole r=25", [1800.0, -1500.0], 25.0, 400.0, 2200.0, v)],
            ..paper_like().scene
        },
        ..paper_like()
    }
}

/// Poles of several radii (one nearly the ball's) and a table whose four legs, 20 mm in
/// radius, stand 600 x 400 mm apart, all in the closed room.
fn poles_legs() -> SimConfig {
    let v = normalized(PAPER_DIRECTION);
    let mut cylinders = vec![
        pole("pole r=90", [-450.0, 650.0], 90.0, 400.0, 2200.0, v),
        pole("pole r=50", [520.0, 300.0], 50.0, 400.0, 2200.0, v),
        pole("pole r=25", [-300.0, -700.0], 25.0, 400.0, 2200.0, v),
        pole("pole r=40", [1300.0, 1400.0], 40.0, 400.0, 2200.0, v),
    ];
    for (i, xy) in [
        [600.0, -700.0],
        [1200.0, -700.0],
        [600.0, -1100.0],
        [1200.0, -1100.0],
    ]
    .into_iter()
    .enumerate()
    {
        cylinders.push(pole(&format!("table leg {i}"), xy, 20.0, 400.0, 720.0, v));
    }
    SimConfig {
        name: "poles-legs".to_owned(),
        notes: "closed room, poles of radius 90, 50, 40 and 25 mm, a table's four 20 mm legs"
            .to_owned(),
        scene: Scene {
            planes: room(v),
            cylinders,
            ..paper_like().scene
        },
        ..paper_like()
    }
}

/// A second ball, of radius 90 mm, whose slices are circles of at most the calibration
/// ball's radius but follow another profile.
fn second_ball() -> SimConfig {
    let v = normalized(PAPER_DIRECTION);
    SimConfig {
        name: "second-ball".to_owned(),
        notes: "a second ball of radius 90 mm at (-560, 880) mm, level with the first".to_owned(),
        scene: Scene {
            other_spheres: vec![sphere([-560.0, 880.0], -10.0, 85.0, v, 90.0)],
            ..paper_like().scene
        },
        ..paper_like()
    }
}

/// A person walking past behind the ball while the rail moves: two legs of radius 60 mm,
/// 250 mm apart, crossing the room 8 mm per mm of rail travel (1.4 m over the 35 stops).
fn walking_legs() -> SimConfig {
    let v = normalized(PAPER_DIRECTION);
    let walk = Vector3::new(8.0, -1.5, 0.0);
    let walk = walk - vec3(v) * vec3(v).dot(&walk);
    let leg = |name: &str, xy: [f64; 2]| MovingCylinder {
        cylinder: pole(name, xy, 60.0, 400.0, 850.0, v),
        velocity_mm_per_mm: arr(walk),
    };
    SimConfig {
        name: "walking-legs".to_owned(),
        notes: "two 60 mm legs walking from x = -900 to +500 mm about 1 m from the lidar"
            .to_owned(),
        scene: Scene {
            moving: vec![
                leg("left leg", [-900.0, 1000.0]),
                leg("right leg", [-650.0, 1050.0]),
            ],
            ..paper_like().scene
        },
        ..paper_like()
    }
}

/// A wall 25 mm behind the ball's back, facing the lidar: the ball's silhouette returns
/// and mixed pixels sit right against a background barely behind it.
fn wall_behind() -> SimConfig {
    let v = normalized(PAPER_DIRECTION);
    let mut scene = paper_like().scene;
    let c: [f64; 2] = [40.0, 498.0];
    let dist = c[0].hypot(c[1]);
    let n = [-c[0] / dist, -c[1] / dist];
    let back = dist + 114.0 + 25.0;
    scene.planes.push(wall(
        "wall behind the ball",
        [-n[0] * back, -n[1] * back],
        n,
        v,
    ));
    SimConfig {
        name: "wall-behind".to_owned(),
        notes: "a wall 25 mm behind the ball, facing the lidar".to_owned(),
        scene,
        lidar: LidarModel {
            mixed_pixel_prob: 0.5,
            ..delta2(0.005)
        },
        ..paper_like()
    }
}

/// The paper's validation (section 2.2): a 300 × 200 × 220 mm instrument box, yawed 45°,
/// on a table 420 mm below the lidar, which scans a vertical plane while the rail moves it
/// horizontally (parallel to the table) in 500 steps of 1 mm; a floor 1200 mm below. No
/// sphere. World axes in frame 0: along = v, up = ŷ made ⟂ v, lateral = up × v; the box
/// stands at (along 250, lateral 300) on the table top. Built by [`BoxOnTable::paper`],
/// which also gives its true planes.
fn box_validation() -> SimConfig {
    SimConfig {
        notes: "300x200x220 mm box (yaw 45 degrees) on a table 420 mm below, scan plane ~vertical, rail horizontal, 500 stops x 1 mm; no sphere".to_owned(),
        ..BoxOnTable::paper().config()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_listed_scenario_exists_and_is_valid() {
        assert!(SCENARIOS.len() >= 8);
        for (name, description) in SCENARIOS {
            let cfg = scenario(name).unwrap_or_else(|| panic!("{name} listed but missing"));
            assert_eq!(cfg.name, *name);
            assert!(!description.is_empty());
            cfg.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        assert!(scenario("no-such-scenario").is_none());
    }

    #[test]
    fn paper_like_straddles_the_centre_with_a_2_mm_offset() {
        let cfg = scenario("paper-like").unwrap();
        let s = cfg.scene.sphere.as_ref().unwrap();
        assert!(
            (s.center_mm[2] - 86.5676).abs() < 1e-3,
            "{}",
            s.center_mm[2]
        );
        let v = cfg.unit_direction().unwrap();
        assert!((s.center_mm[2] - cfg.rail_mm[17] * v[2] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn faults_rail_order_is_a_shuffled_permutation_with_revisits() {
        let cfg = scenario("faults").unwrap();
        assert_eq!(cfg.rail_mm.len(), 37);
        let mut sorted: Vec<f64> = cfg.rail_mm[..35].to_vec();
        sorted.sort_by(f64::total_cmp);
        assert_eq!(sorted, rail(35, 5.0));
        assert!(cfg.rail_mm.windows(2).any(|w| w[1] < w[0]), "not shuffled");
    }

    #[test]
    fn one_sided_stops_are_all_on_one_side() {
        let cfg = scenario("one-sided").unwrap();
        let v = cfg.unit_direction().unwrap();
        let cz = cfg.scene.sphere.as_ref().unwrap().center_mm[2];
        let h: Vec<f64> = cfg.rail_mm.iter().map(|d| cz - d * v[2]).collect();
        assert!(h.iter().all(|&h| h > 5.0 && h < 100.0), "{h:?}");
    }

    #[test]
    fn tilted_is_tilted_by_22_degrees() {
        let cfg = scenario("tilted").unwrap();
        let v = cfg.unit_direction().unwrap();
        assert!((v[2].acos().to_degrees() - 22.0).abs() < 1e-9);
    }
}
