//! A cuboid of known size on a table, scanned while the rail moves the lidar past it: the
//! paper's validation scene (section 2.2) for any box size, pose, rail direction and
//! clutter, with its true planes.
//!
//! World axes in frame 0 (as in the `box-validation` scenario): along = v (the rail),
//! up = `up_hint` made ⟂ v, lateral = up × along. The table top is the plane
//! up·X = −`table_below_mm`; the box stands on it, centred at (along, lateral) =
//! `center_mm`, its first axis yawed by `yaw_deg` from along toward lateral. A point at
//! (along a, lateral l, up u) is a·along + l·lateral + u·up.

use nalgebra::Vector3;

use crate::model::RailToward;
use crate::sim::SimConfig;
use crate::sim::lidar::LidarModel;
use crate::sim::scene::{BoxShape, CylinderShape, PlaneShape, Scene, SphereShape};
use crate::solver::noise::RangeNoise;

/// A box on a table (see the module docs for the axes).
#[derive(Debug, Clone, PartialEq)]
pub struct BoxOnTable {
    /// Scenario name written to the session.
    pub name: String,
    /// Box edge lengths along its own axes (length, width, height), mm.
    pub size_mm: [f64; 3],
    /// Yaw of the box's first axis from the rail direction toward lateral, degrees.
    pub yaw_deg: f64,
    /// Box centre in (along, lateral), mm.
    pub center_mm: [f64; 2],
    /// Table top below the lidar of stop 0 (along up), mm.
    pub table_below_mm: f64,
    /// True rail direction v (normalised when used).
    pub direction: [f64; 3],
    /// Which way "up" is, roughly (made ⟂ v).
    pub up_hint: [f64; 3],
    /// Rail positions of the stops.
    pub rail_mm: Vec<f64>,
    /// A floor this far below the lidar, mm (`None`: no floor).
    pub floor_below_mm: Option<f64>,
    /// Add clutter: a wall behind the table, a 30 mm pole and a 114 mm ball on the table
    /// (the session then carries the ball's radius).
    pub clutter: bool,
    /// The lidar.
    pub lidar: LidarModel,
}

/// A true plane of the scene: n·X = d in frame 0 with n the outward unit normal.
#[derive(Debug, Clone, PartialEq)]
pub struct TruePlane {
    /// "table", "top", "bottom", "+a", "−a", "+b", "−b".
    pub name: String,
    /// Outward unit normal (for the table: up).
    pub normal: [f64; 3],
    /// d, mm.
    pub offset_mm: f64,
    /// Whether some stop's lidar is on the outer side of the plane (a necessary condition
    /// for it to be scanned).
    pub facing_lidar: bool,
}

impl BoxOnTable {
    /// The paper's box (300 × 200 × 220 mm, yaw 45°) and the `box-validation` scenario's
    /// setup: table 420 mm below, floor 1200 mm below, v = the paper's, 500 stops × 1 mm.
    pub fn paper() -> BoxOnTable {
        BoxOnTable {
            name: "box-validation".to_owned(),
            size_mm: [300.0, 200.0, 220.0],
            yaw_deg: 45.0,
            center_mm: [250.0, 300.0],
            table_below_mm: 420.0,
            direction: super::scenario::PAPER_DIRECTION,
            up_hint: [0.0, 1.0, 0.0],
            rail_mm: (0..500).map(f64::from).collect(),
            floor_below_mm: Some(1200.0),
            clutter: false,
            lidar: LidarModel {
                noise: RangeNoise {
                    sigma_mm: 0.8,
                    grazing_floor: 0.2,
                    quantisation_mm: 0.25,
                },
                dropout_prob: 0.005,
                ..LidarModel::default()
            },
        }
    }

    /// (along, lateral, up), unit and orthogonal.
    pub fn axes(&self) -> [Vector3<f64>; 3] {
        let along = Vector3::from(self.direction).normalize();
        let hint = Vector3::from(self.up_hint);
        let up = (hint - along * along.dot(&hint)).normalize();
        [along, up.cross(&along), up]
    }

    /// The box's own axes (a, b = up × a, up) and its centre in frame 0.
    pub fn box_frame(&self) -> ([Vector3<f64>; 3], Vector3<f64>) {
        let [along, lateral, up] = self.axes();
        let yaw = self.yaw_deg.to_radians();
        let a = along * yaw.cos() + lateral * yaw.sin();
        let b = up.cross(&a);
        let c = along * self.center_mm[0]
            + lateral * self.center_mm[1]
            + up * (self.size_mm[2] * 0.5 - self.table_below_mm);
        ([a, b, up], c)
    }

    /// The simulator configuration.
    pub fn config(&self) -> SimConfig {
        let [along, lateral, up] = self.axes();
        let at = |a: f64, l: f64, u: f64| arr(along * a + lateral * l + up * u);
        let table_top = -self.table_below_mm;
        let thickness = 30.0;
        let ([a, _, _], c) = self.box_frame();
        let half = self.size_mm.map(|x| 0.5 * x);
        let mut scene = Scene {
            sphere: None,
            planes: Vec::new(),
            boxes: vec![
                BoxShape {
                    name: "table".to_owned(),
                    center_mm: at(250.0, 150.0, table_top - 0.5 * thickness),
                    up: arr(up),
                    axis: arr(along),
                    half_mm: [700.0, 500.0, 0.5 * thickness],
                    reflectivity: 0.5,
                },
                BoxShape {
                    name: "instrument box".to_owned(),
                    center_mm: arr(c),
                    up: arr(up),
                    axis: arr(a),
                    half_mm: half,
                    reflectivity: 0.7,
                },
            ],
            ..Scene::default()
        };
        if let Some(below) = self.floor_below_mm {
            scene.planes.push(PlaneShape {
                name: "floor".to_owned(),
                normal: arr(up),
                offset_mm: -below,
                bounds: None,
                reflectivity: 0.5,
            });
        }
        if self.clutter {
            // A wall beyond the far edge of the table, and a pole and a ball on the table
            // on the near side of the lidar (lateral < 0), within the rail's reach along
            // v (the scan planes only cross what lies between the first and last stop).
            scene.planes.push(PlaneShape {
                name: "wall".to_owned(),
                normal: arr(-lateral),
                offset_mm: -(150.0 + 500.0 + 400.0),
                bounds: None,
                reflectivity: 0.75,
            });
            scene.cylinders.push(CylinderShape {
                name: "pole".to_owned(),
                base_mm: at(self.center_mm[0] - 100.0, -220.0, table_top),
                axis: arr(up),
                radius_mm: 30.0,
                height_mm: Some(600.0),
                reflectivity: 0.85,
            });
            scene.sphere = Some(SphereShape {
                center_mm: at(self.center_mm[0] + 120.0, -170.0, table_top + 114.0),
                radius_mm: 114.0,
                reflectivity: 0.75,
            });
        }
        SimConfig {
            name: self.name.clone(),
            notes: format!(
                "{}x{}x{} mm box (yaw {} degrees) on a table {} mm below, {} stops{}",
                self.size_mm[0],
                self.size_mm[1],
                self.size_mm[2],
                self.yaw_deg,
                self.table_below_mm,
                self.rail_mm.len(),
                if self.clutter {
                    ", a wall, a pole and a ball"
                } else {
                    ""
                }
            ),
            scene,
            file_sphere_radius_mm: None,
            direction: arr(along),
            rail_toward: if along.z >= 0.0 {
                RailToward::PlusZ
            } else {
                RailToward::MinusZ
            },
            rail_mm: self.rail_mm.clone(),
            revolutions_per_stop: 1,
            lidar: self.lidar.clone(),
            rail_error: crate::sim::RailError::default(),
        }
    }

    /// The table top and the six box faces, outward normals.
    pub fn true_planes(&self) -> Vec<TruePlane> {
        let [_, _, up] = self.axes();
        let ([a, b, w], c) = self.box_frame();
        let half = self.size_mm.map(|x| 0.5 * x);
        let along = self.axes()[0];
        let sensors: Vec<Vector3<f64>> = self
            .rail_mm
            .iter()
            .map(|r| along * (r - self.rail_mm.first().copied().unwrap_or(0.0)))
            .collect();
        let plane = |name: &str, n: Vector3<f64>, d: f64| TruePlane {
            name: name.to_owned(),
            normal: arr(n),
            offset_mm: d,
            facing_lidar: sensors.iter().any(|o| n.dot(o) > d),
        };
        vec![
            plane("table", up, -self.table_below_mm),
            plane("top", w, w.dot(&c) + half[2]),
            plane("bottom", -w, -w.dot(&c) + half[2]),
            plane("+a", a, a.dot(&c) + half[0]),
            plane("-a", -a, -a.dot(&c) + half[0]),
            plane("+b", b, b.dot(&c) + half[1]),
            plane("-b", -b, -b.dot(&c) + half[1]),
        ]
    }
}

fn arr(v: Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}
