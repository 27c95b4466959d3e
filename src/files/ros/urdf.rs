//! A calibration in ROS terms: the rail frame, a URDF prismatic joint and a static transform.
//!
//! Frames. The **lidar frame** is railcal's (x the scan's 0°, z the scan plane's normal). The
//! **rail frame** has its z axis along v, the direction in which the lidar moves as rail_mm
//! increases, its x axis the lidar's x made perpendicular to v (Gram-Schmidt:
//! x_R = (e_x − (e_x·v) v)/‖…‖; it lies in the scan plane exactly when v_x = 0 and within
//! the mounting tilt of it otherwise; the in-plane perpendicular e_z × v would be undefined
//! for a rail exactly normal to the scan plane), and y_R = z_R × x_R. Its origin is the
//! lidar's origin at stop 0 of the calibration session.
//!
//! `lidar_from_rail` = [x_R y_R z_R] (columns in lidar coordinates); the lidar's pose in the
//! rail frame at joint value 0 is its transpose, `rail_from_lidar`, with no translation.
//!
//! Joint. URDF `prismatic`, parent the rail link, child the lidar link, `origin` the rotation
//! `rail_from_lidar` (URDF rpy: fixed-axis roll about x, pitch about y, yaw about z,
//! R = R_z(yaw) R_y(pitch) R_x(roll)), `axis` = v expressed in the joint (= lidar) frame.
//! The joint value is q = (rail_mm − rail_mm₀) / 1000 in metres, rail_mm₀ the rail reading
//! at stop 0: at q the lidar sits at q·v in the lidar frame of stop 0, which is railcal's
//! P(0) = P(k) + d_k v with d_k = 1000 q.

use std::fmt::Write as _;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::model::Calibration;

/// The rail frame of a calibration and what ROS needs of it.
#[derive(Debug, Clone, PartialEq)]
pub struct RailFrame {
    /// v, unit, in lidar coordinates.
    pub direction: Vector3<f64>,
    /// Columns: the rail frame's axes in lidar coordinates.
    pub lidar_from_rail: Rotation3<f64>,
}

impl RailFrame {
    /// The rail frame of `direction` (normalised here).
    #[must_use]
    pub fn new(direction: [f64; 3]) -> RailFrame {
        let v = Vector3::from(direction).normalize();
        // e_x, unless v is (nearly) along it; then e_y: the rail frame stays defined.
        let seed = if v.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let x = (seed - v * seed.dot(&v)).normalize();
        let y = v.cross(&x);
        RailFrame {
            direction: v,
            lidar_from_rail: Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, v])),
        }
    }

    /// The lidar's orientation in the rail frame.
    #[must_use]
    pub fn rail_from_lidar(&self) -> Rotation3<f64> {
        self.lidar_from_rail.inverse()
    }

    /// `rail_from_lidar` as a unit quaternion (x, y, z, w order in ROS messages).
    #[must_use]
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_rotation_matrix(&self.rail_from_lidar())
    }

    /// `rail_from_lidar` as URDF roll, pitch, yaw (radians).
    #[must_use]
    pub fn rpy(&self) -> (f64, f64, f64) {
        let (roll, pitch, yaw) = self.rail_from_lidar().euler_angles();
        // + 0.0 turns a -0.0 into 0.0, which reads better in a file.
        (roll + 0.0, pitch + 0.0, yaw + 0.0)
    }
}

/// Names and travel of the exported joint.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSpec {
    /// The rail (parent) link and TF frame. Default: `rail`.
    pub rail_frame: String,
    /// The lidar (child) link and TF frame. Default: `lidar`.
    pub lidar_frame: String,
    /// The joint's travel relative to stop 0, mm: (lower, upper).
    pub travel_mm: (f64, f64),
    /// The rail reading at stop 0 of the calibration session, when known (written into the
    /// comments so the joint value can be computed from raw readings).
    pub rail_zero_mm: Option<f64>,
    /// The velocity limit written into the URDF, m/s. Default: 0.1.
    pub velocity_m_s: f64,
}

impl JointSpec {
    /// Default names, the given travel, no zero reading.
    #[must_use]
    pub fn with_travel(lower_mm: f64, upper_mm: f64) -> JointSpec {
        JointSpec {
            rail_frame: "rail".to_owned(),
            lidar_frame: "lidar".to_owned(),
            travel_mm: (lower_mm, upper_mm),
            rail_zero_mm: None,
            velocity_m_s: 0.1,
        }
    }

    /// Default names, the session's travel (from stop 0, widened to hold 0) and its stop-0
    /// reading as the joint's zero.
    #[must_use]
    pub fn for_session(session: &crate::model::Session) -> JointSpec {
        let travel = session.travel_mm();
        let lo = travel.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = travel.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        JointSpec {
            travel_mm: (lo.min(0.0), hi.max(0.0)),
            rail_zero_mm: session.stops.first().map(|s| s.rail_mm),
            ..JointSpec::with_travel(0.0, 0.0)
        }
    }
}

/// Escapes text for an XML attribute or comment (`--` cannot appear in a comment).
fn xml_text(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace("--", "- -")
}

/// How the joint value follows from a rail reading: "joint value q = (rail_mm - 12.5) /
/// 1000 m", with the stop-0 reading when it is known (the URDF's comment and
/// `railcal export-ros` both say it).
#[must_use]
pub fn joint_value_formula(spec: &JointSpec) -> String {
    match spec.rail_zero_mm {
        Some(z) => format!("joint value q = (rail_mm - {z}) / 1000 m"),
        None => "joint value q = (rail_mm - rail_mm at stop 0) / 1000 m".to_owned(),
    }
}

/// The joint-value sentence of the URDF's comment.
fn joint_value_text(spec: &JointSpec) -> String {
    match spec.rail_zero_mm {
        Some(z) => format!("{} (rail_mm {z} at stop 0)", joint_value_formula(spec)),
        None => joint_value_formula(spec),
    }
}

/// The calibration as a URDF robot with one prismatic joint (see the module docs).
#[must_use]
pub fn urdf(calibration: &Calibration, spec: &JointSpec) -> String {
    let frame = RailFrame::new(calibration.direction);
    let (roll, pitch, yaw) = frame.rpy();
    let v = frame.direction;
    let rail = xml_text(&spec.rail_frame);
    let lidar = xml_text(&spec.lidar_frame);
    let mut out = String::new();
    out.push_str("<?xml version=\"1.0\"?>\n");
    writeln!(
        out,
        "<!-- railcal {} calibration: v = [{:.9}, {:.9}, {:.9}] in the lidar frame, 1 sigma {:.4} deg.\n     \
         The {rail} frame: z along v (the lidar's travel as rail_mm increases), x the lidar's x made\n     \
         perpendicular to v, origin the lidar's origin at stop 0. {}. -->",
        env!("CARGO_PKG_VERSION"),
        v.x,
        v.y,
        v.z,
        calibration.direction_uncertainty_deg,
        xml_text(&joint_value_text(spec)),
    )
    .ok();
    writeln!(out, "<robot name=\"railcal_rig\">").ok();
    writeln!(out, "  <link name=\"{rail}\"/>").ok();
    writeln!(out, "  <link name=\"{lidar}\"/>").ok();
    writeln!(
        out,
        "  <joint name=\"{rail}_to_{lidar}\" type=\"prismatic\">"
    )
    .ok();
    writeln!(out, "    <parent link=\"{rail}\"/>").ok();
    writeln!(out, "    <child link=\"{lidar}\"/>").ok();
    writeln!(
        out,
        "    <origin xyz=\"0 0 0\" rpy=\"{roll:.12} {pitch:.12} {yaw:.12}\"/>"
    )
    .ok();
    writeln!(
        out,
        "    <axis xyz=\"{:.12} {:.12} {:.12}\"/>",
        v.x, v.y, v.z
    )
    .ok();
    writeln!(
        out,
        "    <limit lower=\"{:.6}\" upper=\"{:.6}\" effort=\"0\" velocity=\"{}\"/>",
        spec.travel_mm.0 / 1000.0,
        spec.travel_mm.1 / 1000.0,
        spec.velocity_m_s
    )
    .ok();
    writeln!(out, "  </joint>").ok();
    writeln!(out, "</robot>").ok();
    out
}

/// The ROS 2 command that publishes the lidar's orientation in the rail frame as a static
/// transform (parent the rail frame, child the lidar frame, no translation: the carriage's
/// position along the rail's z is the moving part).
#[must_use]
pub fn static_transform_command(calibration: &Calibration, spec: &JointSpec) -> String {
    let q = RailFrame::new(calibration.direction).quaternion();
    let q = q.quaternion();
    format!(
        "ros2 run tf2_ros static_transform_publisher --x 0 --y 0 --z 0 \
         --qx {:.12} --qy {:.12} --qz {:.12} --qw {:.12} --frame-id {} --child-frame-id {}",
        q.i, q.j, q.k, q.w, spec.rail_frame, spec.lidar_frame
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: f64 = 1e-12;

    #[test]
    fn rail_frame_puts_v_on_z_and_keeps_x_nearest_the_lidars_x() {
        for dir in [
            [0.0640, -0.0778, 0.9949],
            [0.0, 0.0, 1.0],
            [0.3, 0.1, -0.9],
            [1.0, 0.0, 0.0],
        ] {
            let f = RailFrame::new(dir);
            let v = f.direction;
            let r = f.rail_from_lidar();
            assert!((r * v - Vector3::z()).norm() < TOL, "{dir:?}");
            let m = f.lidar_from_rail.matrix();
            assert!((m.transpose() * m - Matrix3::identity()).norm() < TOL);
            assert!((m.determinant() - 1.0).abs() < TOL);
            let x = m.column(0).into_owned();
            assert!(x.dot(&v).abs() < TOL);
            // The URDF's rpy and the quaternion are the same rotation.
            let (roll, pitch, yaw) = f.rpy();
            let back = Rotation3::from_euler_angles(roll, pitch, yaw);
            assert!((back.matrix() - r.matrix()).norm() < 1e-9, "{dir:?}");
            let q = f.quaternion();
            assert!((q.to_rotation_matrix().matrix() - r.matrix()).norm() < 1e-9);
        }
        // A small tilt: x_R stays within the tilt of the lidar's x.
        let f = RailFrame::new([0.0640, -0.0778, 0.9949]);
        let x = f.lidar_from_rail.matrix().column(0).into_owned();
        assert!(x.x > 0.99);
    }

    #[test]
    fn xml_is_escaped() {
        assert_eq!(
            xml_text("a<b & \"c\" -- d"),
            "a&lt;b &amp; &quot;c&quot; - - d"
        );
    }
}
