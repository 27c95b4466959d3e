//! Scene primitives and ray casting.
//!
//! Everything is in the lidar frame of stop 0 (frame 0), millimetres. A ray is
//! X(t) = o + t·u with |u| = 1, so the hit parameter t is the range in mm. Each
//! `intersect_*` function returns the nearest hit with t > [`MIN_HIT_MM`] together with
//! the unit surface normal at the hit (its sign is not meaningful: the angle of incidence
//! uses cos ι = |u·n|). A ray starting inside a closed solid (sphere, box, capped
//! cylinder) hits the inside of the surface it leaves through.
//!
//! Shapes are plain serialisable data ([f64; 3] vectors) so that a scene can be written
//! into a truth file; directions are normalised when a ray is cast.
//!
//! Moving objects ([`MovingCylinder`], a person's legs) are placed by the rail travel of
//! the stop being scanned ([`PreparedScene::place_moving`]): they stand still during a
//! revolution and have moved by the next stop.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Hits closer than this (mm) are ignored, so a ray never hits the surface it starts on.
pub const MIN_HIT_MM: f64 = 1e-9;

/// Denominators smaller than this count as "ray parallel to the surface".
const PARALLEL_EPS: f64 = 1e-12;

/// A ray X(t) = origin + t·dir in frame 0; `dir` must be a unit vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Start point (the lidar's emitter), mm.
    pub origin: Point3<f64>,
    /// Unit direction.
    pub dir: Vector3<f64>,
}

/// Where a ray meets a surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceHit {
    /// Ray parameter at the hit = distance from the origin, mm.
    pub t_mm: f64,
    /// Unit surface normal at the hit (sign not meaningful).
    pub normal: Vector3<f64>,
}

/// Which object of a [`Scene`] a ray hit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectId {
    /// The calibration sphere.
    Sphere,
    /// `Scene::planes[i]`.
    Plane(usize),
    /// `Scene::boxes[i]`.
    Box(usize),
    /// `Scene::cylinders[i]`.
    Cylinder(usize),
    /// `Scene::other_spheres[i]`: a ball that is not the calibration sphere.
    OtherSphere(usize),
    /// `Scene::moving[i]`.
    Moving(usize),
}

/// The nearest hit of a ray in a scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Which object was hit.
    pub object: ObjectId,
    /// Distance from the ray origin, mm.
    pub t_mm: f64,
    /// Unit surface normal at the hit (sign not meaningful).
    pub normal: Vector3<f64>,
    /// Diffuse reflectivity of the object, in [0, 1] (drives the intensity).
    pub reflectivity: f64,
}

impl Hit {
    /// cos ι = |u·n|, the cosine of the angle of incidence for a ray of direction `dir`.
    pub fn cos_incidence(&self, dir: &Vector3<f64>) -> f64 {
        dir.dot(&self.normal).abs().min(1.0)
    }
}

fn default_reflectivity() -> f64 {
    0.6
}

/// A sphere (the calibration target).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SphereShape {
    /// Centre in frame 0, mm.
    pub center_mm: [f64; 3],
    /// True radius, mm.
    pub radius_mm: f64,
    /// Diffuse reflectivity in [0, 1]. Default: 0.6.
    #[serde(default = "default_reflectivity")]
    pub reflectivity: f64,
}

/// Optional rectangular bounds of a [`PlaneShape`]: the plane is only hit where
/// |(X − c)·a| ≤ half_a and |(X − c)·b| ≤ half_b, with b = n × a.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaneBounds {
    /// Centre c of the rectangle (on the plane), mm.
    pub center_mm: [f64; 3],
    /// In-plane direction a (projected onto the plane and normalised when used).
    pub axis: [f64; 3],
    /// Half extent along a, mm.
    pub half_a_mm: f64,
    /// Half extent along b = n × a, mm.
    pub half_b_mm: f64,
}

/// A plane n·X = offset (floor, wall, table top), infinite unless `bounds` is set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaneShape {
    /// Label for humans ("floor", "wall +y").
    #[serde(default)]
    pub name: String,
    /// Normal n (normalised when used).
    pub normal: [f64; 3],
    /// Offset: the plane is n̂·X = offset_mm with n̂ the normalised normal.
    pub offset_mm: f64,
    /// Optional rectangle the plane is clipped to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bounds: Option<PlaneBounds>,
    /// Diffuse reflectivity in [0, 1]. Default: 0.6.
    #[serde(default = "default_reflectivity")]
    pub reflectivity: f64,
}

/// An oriented box (cuboid).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoxShape {
    /// Label for humans.
    #[serde(default)]
    pub name: String,
    /// Centre in frame 0, mm.
    pub center_mm: [f64; 3],
    /// Third box axis w ("up"), normalised when used.
    pub up: [f64; 3],
    /// First box axis a, made orthogonal to `up` and normalised when used; the second is
    /// b = w × a.
    pub axis: [f64; 3],
    /// Half extents along (a, b, w), mm.
    pub half_mm: [f64; 3],
    /// Diffuse reflectivity in [0, 1]. Default: 0.6.
    #[serde(default = "default_reflectivity")]
    pub reflectivity: f64,
}

/// A circular cylinder (a pole), infinite or of finite height with flat caps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CylinderShape {
    /// Label for humans.
    #[serde(default)]
    pub name: String,
    /// A point on the axis (the bottom cap's centre when `height_mm` is set), mm.
    pub base_mm: [f64; 3],
    /// Axis direction (normalised when used).
    pub axis: [f64; 3],
    /// Radius, mm.
    pub radius_mm: f64,
    /// Height from `base_mm` along `axis`; `None` for an infinite cylinder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_mm: Option<f64>,
    /// Diffuse reflectivity in [0, 1]. Default: 0.6.
    #[serde(default = "default_reflectivity")]
    pub reflectivity: f64,
}

/// A cylinder that moves between stops (a person's leg): at rail travel d (mm from stop
/// 0) its base is `cylinder.base_mm` + d · `velocity_mm_per_mm`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MovingCylinder {
    /// The cylinder as placed at travel 0.
    pub cylinder: CylinderShape,
    /// Displacement of the base per mm of rail travel, frame 0 (mm/mm).
    pub velocity_mm_per_mm: [f64; 3],
}

/// Everything a lidar ray can hit, in frame 0.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// The calibration sphere, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sphere: Option<SphereShape>,
    /// Floors, walls, table tops.
    #[serde(default)]
    pub planes: Vec<PlaneShape>,
    /// Oriented boxes.
    #[serde(default)]
    pub boxes: Vec<BoxShape>,
    /// Cylinders (poles).
    #[serde(default)]
    pub cylinders: Vec<CylinderShape>,
    /// Balls other than the calibration sphere (another target, a decoy).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub other_spheres: Vec<SphereShape>,
    /// Objects that move between stops.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub moving: Vec<MovingCylinder>,
}

fn v3(a: &[f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn p3(a: &[f64; 3]) -> Point3<f64> {
    Point3::new(a[0], a[1], a[2])
}

/// Normalised copy of `a`, or `None` for a zero or non-finite vector.
pub(crate) fn unit(a: &[f64; 3]) -> Option<Vector3<f64>> {
    let v = v3(a);
    let n = v.norm();
    (n.is_finite() && n > 0.0).then(|| v / n)
}

/// Ray against the sphere ‖X − c‖ = r.
///
/// With w = o − c, b = u·w and γ = ‖w‖² − r², the roots are t = −b ± √(b² − γ). They are
/// computed in the cancellation-free form t₁ = −b − sign(b)√Δ, t₂ = γ/t₁. A tangent ray
/// (Δ = 0) hits once; a ray from inside hits the far root.
pub fn intersect_sphere(ray: &Ray, center: &Point3<f64>, radius_mm: f64) -> Option<SurfaceHit> {
    let w = ray.origin - center;
    let b = ray.dir.dot(&w);
    let gamma = w.norm_squared() - radius_mm * radius_mm;
    let disc = b * b - gamma;
    if disc.is_nan() || disc < 0.0 {
        return None;
    }
    let q = -b - b.signum() * disc.sqrt();
    let (t1, t2) = if q == 0.0 { (0.0, 0.0) } else { (q, gamma / q) };
    let (near, far) = if t1 <= t2 { (t1, t2) } else { (t2, t1) };
    let t = if near > MIN_HIT_MM {
        near
    } else if far > MIN_HIT_MM {
        far
    } else {
        return None;
    };
    let x = ray.origin + ray.dir * t;
    Some(SurfaceHit {
        t_mm: t,
        normal: (x - center) / radius_mm,
    })
}

/// Ray against the plane n·X = offset (`normal` must be a unit vector).
pub fn intersect_plane(ray: &Ray, normal: &Vector3<f64>, offset_mm: f64) -> Option<SurfaceHit> {
    let den = normal.dot(&ray.dir);
    if den.abs() < PARALLEL_EPS {
        return None;
    }
    let t = (offset_mm - normal.dot(&ray.origin.coords)) / den;
    (t > MIN_HIT_MM && t.is_finite()).then_some(SurfaceHit {
        t_mm: t,
        normal: *normal,
    })
}

/// Ray against an oriented box by the slab method.
///
/// `axes` are the box's orthonormal axes (columns of its rotation), `half_mm` the half
/// extents along them. In box coordinates o' = Rᵀ(o − c), u' = Rᵀu, each axis i gives the
/// slab interval t ∈ [(−hᵢ − o'ᵢ)/u'ᵢ, (hᵢ − o'ᵢ)/u'ᵢ]; the ray is inside the box on the
/// intersection [t_in, t_out] of the three. The hit is t_in (entry face) or, from inside,
/// t_out (exit face).
pub fn intersect_box(
    ray: &Ray,
    center: &Point3<f64>,
    axes: &[Vector3<f64>; 3],
    half_mm: &[f64; 3],
) -> Option<SurfaceHit> {
    let w = ray.origin - center;
    let mut t_in = f64::NEG_INFINITY;
    let mut t_out = f64::INFINITY;
    let mut n_in = axes[0];
    let mut n_out = axes[0];
    for (axis, &h) in axes.iter().zip(half_mm) {
        let o = axis.dot(&w);
        let d = axis.dot(&ray.dir);
        if d.abs() < PARALLEL_EPS {
            if o.abs() > h {
                return None;
            }
            continue;
        }
        let ta = (-h - o) / d;
        let tb = (h - o) / d;
        let (lo, hi) = if ta <= tb { (ta, tb) } else { (tb, ta) };
        if lo > t_in {
            t_in = lo;
            n_in = *axis;
        }
        if hi < t_out {
            t_out = hi;
            n_out = *axis;
        }
    }
    if t_in > t_out {
        return None;
    }
    if t_in > MIN_HIT_MM {
        Some(SurfaceHit {
            t_mm: t_in,
            normal: n_in,
        })
    } else if t_out > MIN_HIT_MM && t_out.is_finite() {
        Some(SurfaceHit {
            t_mm: t_out,
            normal: n_out,
        })
    } else {
        None
    }
}

/// Ray against a circular cylinder of unit `axis` through `base`, radius r, infinite
/// (`height_mm = None`) or spanning s ∈ [0, h] along the axis with flat caps.
///
/// Side: with w = o − b, the components perpendicular to the axis w⊥ = w − (w·a)a and
/// u⊥ = u − (u·a)a solve ‖w⊥ + t u⊥‖² = r², a quadratic in t; a root counts when its axial
/// coordinate s = (w + t u)·a lies in [0, h]. Caps: the planes s = 0 and s = h, inside
/// radius r.
pub fn intersect_cylinder(
    ray: &Ray,
    base: &Point3<f64>,
    axis: &Vector3<f64>,
    radius_mm: f64,
    height_mm: Option<f64>,
) -> Option<SurfaceHit> {
    let w = ray.origin - base;
    let w_perp = w - axis * axis.dot(&w);
    let u_perp = ray.dir - axis * axis.dot(&ray.dir);
    let axial = |t: f64| axis.dot(&(w + ray.dir * t));
    let in_height = |t: f64| height_mm.is_none_or(|h| (0.0..=h).contains(&axial(t)));
    let mut best: Option<SurfaceHit> = None;
    let mut consider = |t: f64, normal: Vector3<f64>| {
        if t > MIN_HIT_MM && t.is_finite() && best.is_none_or(|b| t < b.t_mm) {
            best = Some(SurfaceHit { t_mm: t, normal });
        }
    };
    let a = u_perp.norm_squared();
    if a > PARALLEL_EPS {
        let b = u_perp.dot(&w_perp);
        let gamma = w_perp.norm_squared() - radius_mm * radius_mm;
        let disc = b * b - a * gamma;
        if disc >= 0.0 {
            let q = -b - b.signum() * disc.sqrt();
            let roots = if q == 0.0 {
                [0.0, 0.0]
            } else {
                [q / a, gamma / q]
            };
            for t in roots {
                if in_height(t) {
                    consider(t, (w_perp + u_perp * t) / radius_mm);
                }
            }
        }
    }
    if let Some(h) = height_mm {
        let d = axis.dot(&ray.dir);
        if d.abs() > PARALLEL_EPS {
            for s in [0.0, h] {
                let t = (s - axis.dot(&w)) / d;
                let radial = w_perp + u_perp * t;
                if radial.norm_squared() <= radius_mm * radius_mm {
                    consider(t, *axis);
                }
            }
        }
    }
    best
}

/// A scene with its directions normalised once, ready for casting many rays.
#[derive(Debug, Clone)]
pub struct PreparedScene {
    sphere: Option<PreparedSphere>,
    planes: Vec<PreparedPlane>,
    boxes: Vec<PreparedBox>,
    cylinders: Vec<PreparedCylinder>,
    other_spheres: Vec<PreparedSphere>,
    moving: Vec<PreparedMoving>,
}

#[derive(Debug, Clone)]
struct PreparedMoving {
    /// The cylinder where it stands now.
    placed: PreparedCylinder,
    /// Its base at travel 0.
    base0: Point3<f64>,
    velocity: Vector3<f64>,
}

#[derive(Debug, Clone)]
struct PreparedSphere {
    center: Point3<f64>,
    radius_mm: f64,
    reflectivity: f64,
}

#[derive(Debug, Clone)]
struct PreparedBounds {
    center: Point3<f64>,
    a: Vector3<f64>,
    b: Vector3<f64>,
    half_a_mm: f64,
    half_b_mm: f64,
}

#[derive(Debug, Clone)]
struct PreparedPlane {
    normal: Vector3<f64>,
    offset_mm: f64,
    bounds: Option<PreparedBounds>,
    reflectivity: f64,
}

#[derive(Debug, Clone)]
struct PreparedBox {
    center: Point3<f64>,
    axes: [Vector3<f64>; 3],
    half_mm: [f64; 3],
    reflectivity: f64,
}

#[derive(Debug, Clone)]
struct PreparedCylinder {
    base: Point3<f64>,
    axis: Vector3<f64>,
    radius_mm: f64,
    height_mm: Option<f64>,
    reflectivity: f64,
}

/// A scene that cannot be ray-cast.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// A direction is zero or not finite.
    #[error("{what}: direction is zero or not finite")]
    BadDirection {
        /// Which object.
        what: String,
    },
    /// A size (radius, half extent, height) is not a positive finite number.
    #[error("{what}: size {value} is not a positive finite number")]
    BadSize {
        /// Which object.
        what: String,
        /// The offending value.
        value: f64,
    },
    /// A position is not finite.
    #[error("{what}: position is not finite")]
    BadPosition {
        /// Which object.
        what: String,
    },
}

fn check_size(what: &str, value: f64) -> Result<f64, SceneError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(SceneError::BadSize {
            what: what.to_owned(),
            value,
        })
    }
}

fn check_point(what: &str, p: &[f64; 3]) -> Result<Point3<f64>, SceneError> {
    if p.iter().all(|x| x.is_finite()) {
        Ok(p3(p))
    } else {
        Err(SceneError::BadPosition {
            what: what.to_owned(),
        })
    }
}

fn check_dir(what: &str, d: &[f64; 3]) -> Result<Vector3<f64>, SceneError> {
    unit(d).ok_or_else(|| SceneError::BadDirection {
        what: what.to_owned(),
    })
}

impl Scene {
    /// Validates the scene and normalises its directions.
    ///
    /// # Errors
    /// A zero or non-finite direction, a non-positive size or a non-finite position.
    pub fn prepare(&self) -> Result<PreparedScene, SceneError> {
        let sphere = match &self.sphere {
            Some(s) => Some(PreparedSphere {
                center: check_point("sphere", &s.center_mm)?,
                radius_mm: check_size("sphere radius", s.radius_mm)?,
                reflectivity: s.reflectivity,
            }),
            None => None,
        };
        let mut planes = Vec::with_capacity(self.planes.len());
        for (i, p) in self.planes.iter().enumerate() {
            let what = format!("planes[{i}]");
            let normal = check_dir(&what, &p.normal)?;
            if !p.offset_mm.is_finite() {
                return Err(SceneError::BadPosition { what });
            }
            let bounds = match &p.bounds {
                Some(b) => {
                    let c = check_point(&what, &b.center_mm)?;
                    let a = v3(&b.axis) - normal * normal.dot(&v3(&b.axis));
                    let a = unit(&[a.x, a.y, a.z])
                        .ok_or_else(|| SceneError::BadDirection { what: what.clone() })?;
                    let bb = normal.cross(&a);
                    Some(PreparedBounds {
                        center: c,
                        a,
                        b: bb,
                        half_a_mm: check_size(&what, b.half_a_mm)?,
                        half_b_mm: check_size(&what, b.half_b_mm)?,
                    })
                }
                None => None,
            };
            planes.push(PreparedPlane {
                normal,
                offset_mm: p.offset_mm,
                bounds,
                reflectivity: p.reflectivity,
            });
        }
        let mut boxes = Vec::with_capacity(self.boxes.len());
        for (i, b) in self.boxes.iter().enumerate() {
            let what = format!("boxes[{i}]");
            let c = check_point(&what, &b.center_mm)?;
            let up = check_dir(&what, &b.up)?;
            let a = v3(&b.axis) - up * up.dot(&v3(&b.axis));
            let a = unit(&[a.x, a.y, a.z])
                .ok_or_else(|| SceneError::BadDirection { what: what.clone() })?;
            let bb = up.cross(&a);
            let half = [
                check_size(&what, b.half_mm[0])?,
                check_size(&what, b.half_mm[1])?,
                check_size(&what, b.half_mm[2])?,
            ];
            boxes.push(PreparedBox {
                center: c,
                axes: [a, bb, up],
                half_mm: half,
                reflectivity: b.reflectivity,
            });
        }
        let mut cylinders = Vec::with_capacity(self.cylinders.len());
        for (i, c) in self.cylinders.iter().enumerate() {
            cylinders.push(prepare_cylinder(&format!("cylinders[{i}]"), c)?);
        }
        let mut other_spheres = Vec::with_capacity(self.other_spheres.len());
        for (i, s) in self.other_spheres.iter().enumerate() {
            let what = format!("other_spheres[{i}]");
            other_spheres.push(PreparedSphere {
                center: check_point(&what, &s.center_mm)?,
                radius_mm: check_size(&what, s.radius_mm)?,
                reflectivity: s.reflectivity,
            });
        }
        let mut moving = Vec::with_capacity(self.moving.len());
        for (i, m) in self.moving.iter().enumerate() {
            let what = format!("moving[{i}]");
            let placed = prepare_cylinder(&what, &m.cylinder)?;
            moving.push(PreparedMoving {
                base0: placed.base,
                velocity: check_point(&what, &m.velocity_mm_per_mm)?.coords,
                placed,
            });
        }
        Ok(PreparedScene {
            sphere,
            planes,
            boxes,
            cylinders,
            other_spheres,
            moving,
        })
    }
}

fn prepare_cylinder(what: &str, c: &CylinderShape) -> Result<PreparedCylinder, SceneError> {
    let height = match c.height_mm {
        Some(h) => Some(check_size(what, h)?),
        None => None,
    };
    Ok(PreparedCylinder {
        base: check_point(what, &c.base_mm)?,
        axis: check_dir(what, &c.axis)?,
        radius_mm: check_size(what, c.radius_mm)?,
        height_mm: height,
        reflectivity: c.reflectivity,
    })
}

impl PreparedScene {
    /// Places the moving objects where they stand at rail travel `travel_mm` (from stop
    /// 0); [`Scene::prepare`] places them at travel 0.
    pub fn place_moving(&mut self, travel_mm: f64) {
        for m in &mut self.moving {
            m.placed.base = m.base0 + m.velocity * travel_mm;
        }
    }

    /// True when the scene holds objects that move between stops.
    pub fn has_moving(&self) -> bool {
        !self.moving.is_empty()
    }

    /// The nearest hit of `ray` among all objects, if any.
    pub fn cast(&self, ray: &Ray) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut consider = |object: ObjectId, hit: Option<SurfaceHit>, reflectivity: f64| {
            if let Some(h) = hit
                && best.is_none_or(|b| h.t_mm < b.t_mm)
            {
                best = Some(Hit {
                    object,
                    t_mm: h.t_mm,
                    normal: h.normal,
                    reflectivity,
                });
            }
        };
        if let Some(sp) = &self.sphere {
            consider(
                ObjectId::Sphere,
                intersect_sphere(ray, &sp.center, sp.radius_mm),
                sp.reflectivity,
            );
        }
        for (i, p) in self.planes.iter().enumerate() {
            let hit = intersect_plane(ray, &p.normal, p.offset_mm).filter(|h| {
                p.bounds.as_ref().is_none_or(|b| {
                    let x = ray.origin + ray.dir * h.t_mm - b.center;
                    x.dot(&b.a).abs() <= b.half_a_mm && x.dot(&b.b).abs() <= b.half_b_mm
                })
            });
            consider(ObjectId::Plane(i), hit, p.reflectivity);
        }
        for (i, b) in self.boxes.iter().enumerate() {
            consider(
                ObjectId::Box(i),
                intersect_box(ray, &b.center, &b.axes, &b.half_mm),
                b.reflectivity,
            );
        }
        for (i, c) in self.cylinders.iter().enumerate() {
            let hit = intersect_cylinder(ray, &c.base, &c.axis, c.radius_mm, c.height_mm);
            consider(ObjectId::Cylinder(i), hit, c.reflectivity);
        }
        for (i, sp) in self.other_spheres.iter().enumerate() {
            consider(
                ObjectId::OtherSphere(i),
                intersect_sphere(ray, &sp.center, sp.radius_mm),
                sp.reflectivity,
            );
        }
        for (i, m) in self.moving.iter().enumerate() {
            let c = &m.placed;
            let hit = intersect_cylinder(ray, &c.base, &c.axis, c.radius_mm, c.height_mm);
            consider(ObjectId::Moving(i), hit, c.reflectivity);
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: f64 = 1e-9;

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray {
        Ray {
            origin: p3(&o),
            dir: unit(&d).unwrap(),
        }
    }

    #[test]
    fn sphere_head_on_gives_the_analytic_range() {
        let c = Point3::new(0.0, 500.0, 0.0);
        let h = intersect_sphere(&ray([0.0; 3], [0.0, 1.0, 0.0]), &c, 114.0).unwrap();
        assert!((h.t_mm - 386.0).abs() < TOL, "{}", h.t_mm);
        assert!((h.normal - Vector3::new(0.0, -1.0, 0.0)).norm() < TOL);
    }

    #[test]
    fn sphere_off_axis_gives_the_analytic_range() {
        // Ray along +x at height y0 = 60 past a sphere centred on the x axis at 500.
        let c = Point3::new(500.0, 0.0, 0.0);
        let h = intersect_sphere(&ray([0.0, 60.0, 0.0], [1.0, 0.0, 0.0]), &c, 114.0).unwrap();
        let expected = 500.0 - (114.0f64 * 114.0 - 60.0 * 60.0).sqrt();
        assert!((h.t_mm - expected).abs() < TOL, "{} vs {expected}", h.t_mm);
        let x = Point3::new(h.t_mm, 60.0, 0.0);
        assert!(((x - c).norm() - 114.0).abs() < TOL);
    }

    #[test]
    fn sphere_tangent_ray_hits_once_at_the_tangent_point() {
        let c = Point3::new(500.0, 114.0, 0.0);
        let h = intersect_sphere(&ray([0.0; 3], [1.0, 0.0, 0.0]), &c, 114.0).unwrap();
        assert!((h.t_mm - 500.0).abs() < 1e-6, "{}", h.t_mm);
        assert!(
            h.normal.x.abs() < 1e-6,
            "normal ⟂ ray at a tangent: {:?}",
            h.normal
        );
    }

    #[test]
    fn sphere_from_inside_hits_the_far_side() {
        let c = Point3::new(10.0, 0.0, 0.0);
        let h = intersect_sphere(&ray([0.0; 3], [1.0, 0.0, 0.0]), &c, 100.0).unwrap();
        assert!((h.t_mm - 110.0).abs() < TOL);
        let h = intersect_sphere(&ray([0.0; 3], [-1.0, 0.0, 0.0]), &c, 100.0).unwrap();
        assert!((h.t_mm - 90.0).abs() < TOL);
    }

    #[test]
    fn sphere_misses() {
        let c = Point3::new(500.0, 0.0, 0.0);
        // Passes beside it.
        assert!(intersect_sphere(&ray([0.0, 114.5, 0.0], [1.0, 0.0, 0.0]), &c, 114.0).is_none());
        // Sphere behind the ray.
        assert!(intersect_sphere(&ray([0.0; 3], [-1.0, 0.0, 0.0]), &c, 114.0).is_none());
    }

    #[test]
    fn plane_hits_in_front_only() {
        let n = Vector3::new(0.0, -1.0, 0.0);
        // Plane y = 1600 written as n·X = −1600.
        let h = intersect_plane(&ray([0.0; 3], [0.0, 1.0, 0.0]), &n, -1600.0).unwrap();
        assert!((h.t_mm - 1600.0).abs() < TOL);
        let d = [60f64.to_radians().cos(), 60f64.to_radians().sin(), 0.0];
        let r = ray([0.0; 3], [d[1], d[0], 0.0]);
        let h = intersect_plane(&r, &n, -1600.0).unwrap();
        assert!((h.t_mm - 3200.0).abs() < 1e-9, "{}", h.t_mm);
        assert!((h.normal.dot(&r.dir).abs() - 0.5).abs() < 1e-12);
        assert!(intersect_plane(&ray([0.0; 3], [0.0, -1.0, 0.0]), &n, -1600.0).is_none());
        assert!(intersect_plane(&ray([0.0; 3], [1.0, 0.0, 0.0]), &n, -1600.0).is_none());
    }

    #[test]
    fn bounded_plane_is_clipped() {
        let scene = Scene {
            planes: vec![PlaneShape {
                name: "table".into(),
                normal: [0.0, 1.0, 0.0],
                offset_mm: 500.0,
                bounds: Some(PlaneBounds {
                    center_mm: [0.0, 500.0, 0.0],
                    axis: [1.0, 0.0, 0.0],
                    half_a_mm: 100.0,
                    half_b_mm: 100.0,
                }),
                reflectivity: 0.5,
            }],
            ..Scene::default()
        };
        let s = scene.prepare().unwrap();
        let hit = s.cast(&ray([0.0; 3], [0.0, 1.0, 0.0])).unwrap();
        assert!((hit.t_mm - 500.0).abs() < TOL);
        assert!(s.cast(&ray([0.0; 3], [1.0, 1.0, 0.0])).is_none());
    }

    #[test]
    fn box_slab_entry_exit_and_miss() {
        let c = Point3::new(0.0, 1000.0, 0.0);
        let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
        let half = [200.0, 100.0, 50.0];
        let h = intersect_box(&ray([0.0; 3], [0.0, 1.0, 0.0]), &c, &axes, &half).unwrap();
        assert!((h.t_mm - 900.0).abs() < TOL);
        assert!((h.normal.y.abs() - 1.0).abs() < TOL);
        // From inside: exits through the far face.
        let h = intersect_box(&ray([0.0, 1000.0, 0.0], [1.0, 0.0, 0.0]), &c, &axes, &half).unwrap();
        assert!((h.t_mm - 200.0).abs() < TOL);
        assert!((h.normal.x.abs() - 1.0).abs() < TOL);
        // Passes above (|z| > 50) and beside.
        assert!(intersect_box(&ray([0.0, 0.0, 60.0], [0.0, 1.0, 0.0]), &c, &axes, &half).is_none());
        assert!(intersect_box(&ray([0.0; 3], [1.0, 1.0, 0.0]), &c, &axes, &half).is_none());
        // Behind.
        assert!(intersect_box(&ray([0.0; 3], [0.0, -1.0, 0.0]), &c, &axes, &half).is_none());
    }

    #[test]
    fn rotated_box_hits_its_corner_face() {
        // A cube of half 100 at (0, 1000) rotated 45° about z: nearest point at y = 1000 − 100√2.
        let s = Scene {
            boxes: vec![BoxShape {
                name: "cube".into(),
                center_mm: [0.0, 1000.0, 0.0],
                up: [0.0, 0.0, 1.0],
                axis: [1.0, 1.0, 0.0],
                half_mm: [100.0, 100.0, 100.0],
                reflectivity: 0.5,
            }],
            ..Scene::default()
        };
        let p = s.prepare().unwrap();
        let r = ray([1e-3, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let hit = p.cast(&r).unwrap();
        let expected = 1000.0 - 100.0 * 2f64.sqrt() + 1e-3;
        assert!(
            (hit.t_mm - expected).abs() < 1e-6,
            "{} vs {expected}",
            hit.t_mm
        );
        assert!((hit.cos_incidence(&r.dir) - 0.5f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn cylinder_side_caps_and_miss() {
        let base = Point3::new(0.0, 500.0, -100.0);
        let axis = Vector3::z();
        let h =
            intersect_cylinder(&ray([0.0; 3], [0.0, 1.0, 0.0]), &base, &axis, 30.0, None).unwrap();
        assert!((h.t_mm - 470.0).abs() < TOL);
        let x = [0.0, 500.0 - (30.0f64 * 30.0 - 10.0 * 10.0).sqrt(), 0.0];
        let h = intersect_cylinder(
            &ray([10.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
            &base,
            &axis,
            30.0,
            None,
        )
        .unwrap();
        assert!((h.t_mm - x[1]).abs() < TOL);
        // Finite height 200 (z in [−100, 100]): a ray at z = 150 misses, at z = 50 hits.
        let hit = |o| intersect_cylinder(&ray(o, [0.0, 1.0, 0.0]), &base, &axis, 30.0, Some(200.0));
        assert!(hit([0.0, 0.0, 150.0]).is_none());
        assert!((hit([0.0, 0.0, 50.0]).unwrap().t_mm - 470.0).abs() < TOL);
        // Straight down the axis onto the top cap.
        let down = intersect_cylinder(
            &ray([0.0, 500.0, 300.0], [0.0, 0.0, -1.0]),
            &base,
            &axis,
            30.0,
            Some(200.0),
        )
        .unwrap();
        assert!((down.t_mm - 200.0).abs() < TOL);
        // From inside an infinite pole: the far wall.
        let inside = intersect_cylinder(
            &ray([0.0, 500.0, 0.0], [1.0, 0.0, 0.0]),
            &base,
            &axis,
            30.0,
            None,
        )
        .unwrap();
        assert!((inside.t_mm - 30.0).abs() < TOL);
        // Beside it.
        assert!(
            intersect_cylinder(
                &ray([31.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
                &base,
                &axis,
                30.0,
                None
            )
            .is_none()
        );
    }

    #[test]
    fn tilted_cylinder_cross_section() {
        // Axis tilted in the y-z plane by 30°: the horizontal cross-section is an ellipse
        // with semi-axis r / cos 30° along y.
        let a = 30f64.to_radians();
        let axis = Vector3::new(0.0, a.sin(), a.cos());
        let base = Point3::new(0.0, 1000.0, 0.0);
        let h =
            intersect_cylinder(&ray([0.0; 3], [0.0, 1.0, 0.0]), &base, &axis, 50.0, None).unwrap();
        assert!(
            (h.t_mm - (1000.0 - 50.0 / a.cos())).abs() < 1e-9,
            "{}",
            h.t_mm
        );
    }

    #[test]
    fn scene_takes_the_nearest_object() {
        let scene = Scene {
            sphere: Some(SphereShape {
                center_mm: [0.0, 500.0, 0.0],
                radius_mm: 114.0,
                reflectivity: 0.9,
            }),
            planes: vec![PlaneShape {
                name: "wall".into(),
                normal: [0.0, -1.0, 0.0],
                offset_mm: -1600.0,
                bounds: None,
                reflectivity: 0.5,
            }],
            cylinders: vec![CylinderShape {
                name: "pole".into(),
                base_mm: [300.0, 300.0, 0.0],
                axis: [0.0, 0.0, 1.0],
                radius_mm: 30.0,
                height_mm: None,
                reflectivity: 0.5,
            }],
            ..Scene::default()
        };
        let s = scene.prepare().unwrap();
        let hit = s.cast(&ray([0.0; 3], [0.0, 1.0, 0.0])).unwrap();
        assert_eq!(hit.object, ObjectId::Sphere);
        assert!((hit.t_mm - 386.0).abs() < TOL);
        let hit = s.cast(&ray([0.0; 3], [1.0, 1.0, 0.0])).unwrap();
        assert_eq!(hit.object, ObjectId::Cylinder(0));
        let hit = s.cast(&ray([-300.0, 0.0, 0.0], [0.0, 1.0, 0.0])).unwrap();
        assert_eq!(hit.object, ObjectId::Plane(0));
        assert!((hit.t_mm - 1600.0).abs() < TOL);
    }

    #[test]
    fn bad_shapes_are_rejected() {
        let bad = Scene {
            sphere: Some(SphereShape {
                center_mm: [0.0; 3],
                radius_mm: -1.0,
                reflectivity: 0.5,
            }),
            ..Scene::default()
        };
        assert!(matches!(bad.prepare(), Err(SceneError::BadSize { .. })));
        let bad = Scene {
            planes: vec![PlaneShape {
                name: String::new(),
                normal: [0.0; 3],
                offset_mm: 0.0,
                bounds: None,
                reflectivity: 0.5,
            }],
            ..Scene::default()
        };
        assert!(matches!(
            bad.prepare(),
            Err(SceneError::BadDirection { .. })
        ));
    }
}
