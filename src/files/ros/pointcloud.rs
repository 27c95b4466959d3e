//! An assembled cloud as a `sensor_msgs/msg/PointCloud2` message in an MCAP file, which
//! Foxglove opens directly and `ros2 bag play` replays for RViz.
//!
//! Layout: unorganised (`height` 1), little-endian, `point_step` 20: `x`, `y`, `z` float32 in
//! metres (ROS's unit) at offsets 0, 4, 8, `intensity` float32 at 12, `stop` uint32 at 16.
//! The points are in the lidar frame of stop 0; `frame_id` names it (set RViz's fixed frame
//! to it, or publish it with `railcal export-ros`'s transform).

use std::path::Path;

use super::bag::write_mcap;
use super::cdr::Encoding;
use super::msgs::{
    Header, POINT_FIELD_FLOAT32, POINT_FIELD_UINT32, PointCloud2, PointField, Time, types,
};
use crate::files::FileError;
use crate::files::ply::{PlyPoint, check_finite};

/// Bytes per point.
pub const POINT_STEP: u32 = 20;

/// The cloud as one PointCloud2 message (coordinates converted from mm to m).
#[must_use]
pub fn point_cloud2(points: &[PlyPoint], frame_id: &str, stamp: Time) -> PointCloud2 {
    let field = |name: &str, offset: u32, datatype: u8| PointField {
        name: name.to_owned(),
        offset,
        datatype,
        count: 1,
    };
    let mut data = Vec::with_capacity(points.len() * POINT_STEP as usize);
    for p in points {
        for c in p.xyz_mm {
            data.extend_from_slice(&((c * 1e-3) as f32).to_le_bytes());
        }
        data.extend_from_slice(&p.intensity.to_le_bytes());
        data.extend_from_slice(&p.stop.to_le_bytes());
    }
    let width = u32::try_from(points.len()).unwrap_or(u32::MAX);
    PointCloud2 {
        header: Header {
            stamp,
            frame_id: frame_id.to_owned(),
        },
        height: 1,
        width,
        fields: vec![
            field("x", 0, POINT_FIELD_FLOAT32),
            field("y", 4, POINT_FIELD_FLOAT32),
            field("z", 8, POINT_FIELD_FLOAT32),
            field("intensity", 12, POINT_FIELD_FLOAT32),
            field("stop", 16, POINT_FIELD_UINT32),
        ],
        is_bigendian: false,
        point_step: POINT_STEP,
        row_step: width.saturating_mul(POINT_STEP),
        data,
        is_dense: true,
    }
}

/// Writes the cloud as an MCAP file with one PointCloud2 message on `topic`, atomically.
///
/// # Errors
/// A point that is not finite as a 32-bit float, or the OS or MCAP writer's error.
pub fn write_point_cloud_mcap(
    path: &Path,
    points: &[PlyPoint],
    topic: &str,
    frame_id: &str,
    stamp: Time,
) -> Result<(), FileError> {
    let name = path.display().to_string();
    check_finite(points, &name)?;
    let message = point_cloud2(points, frame_id, stamp).encode(Encoding::CDR_LE);
    let log_time = u64::try_from(stamp.sec).unwrap_or(0) * 1_000_000_000 + u64::from(stamp.nanosec);
    let mut bytes = std::io::Cursor::new(Vec::new());
    write_mcap(
        &mut bytes,
        &[(topic, types::POINT_CLOUD2)],
        &[(0, log_time, message)],
    )
    .map_err(|message| FileError::Cloud {
        file: name.clone(),
        message,
    })?;
    crate::files::write_atomic(path, bytes.get_ref())
}
