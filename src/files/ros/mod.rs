//! ROS 2 interchange: rosbag2 recordings in (MCAP or sqlite3 storage), and out: a calibration as a URDF joint
//! and a static transform, an assembled cloud as `sensor_msgs/msg/PointCloud2` in MCAP.
//!
//! - [`cdr`]: the OMG CDR encoding of ROS 2 messages (XCDR1 and XCDR2, either byte order).
//! - [`msgs`]: the few message types railcal reads and writes.
//! - [`bag`]: the messages of a bag by topic, with their types (MCAP storage, compression).
//! - [`sqlite`]: rosbag2's sqlite3 storage (`.db3`) for [`bag`].
//! - [`import`]: a bag's LaserScan and rail topics into a session, stop-and-go or continuous.
//! - [`pointcloud`]: an assembled cloud as a one-message MCAP of PointCloud2.
//! - [`urdf`]: the rail frame, the URDF prismatic joint and the static transform.

pub mod bag;
pub mod cdr;
pub mod import;
pub mod msgs;
pub mod pointcloud;
mod sqlite;
pub mod urdf;

pub use urdf::{JointSpec, RailFrame, static_transform_command, urdf};
