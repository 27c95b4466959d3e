//! The ROS 2 message types railcal reads (`sensor_msgs/msg/LaserScan`,
//! `sensor_msgs/msg/JointState`, `std_msgs/msg/Float64`, `std_msgs/msg/Float32`) and writes
//! (those, for tests and tools, and `sensor_msgs/msg/PointCloud2`), with their `ros2msg`
//! definitions for MCAP schemas. Field order and types follow the message definitions of
//! ROS 2 (common_interfaces, rcl_interfaces): CDR has no field names, so the order is the
//! format.

use super::cdr::{CdrError, CdrReader, CdrWriter, Encoding};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, 0..1e9.
    pub nanosec: u32,
}

impl Time {
    /// Seconds as a float.
    #[must_use]
    pub fn seconds(self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }

    /// The time of `nanos` nanoseconds (e.g. an MCAP log time).
    #[must_use]
    pub fn from_nanos(nanos: u64) -> Time {
        Time {
            sec: i32::try_from(nanos / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (nanos % 1_000_000_000) as u32,
        }
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Time, CdrError> {
        Ok(Time {
            sec: r.read_i32()?,
            nanosec: r.read_u32()?,
        })
    }

    fn write(self, w: &mut CdrWriter) {
        w.write_i32(self.sec);
        w.write_u32(self.nanosec);
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Header {
    /// When the data was acquired.
    pub stamp: Time,
    /// The frame the data is in.
    pub frame_id: String,
}

impl Header {
    fn read(r: &mut CdrReader<'_>) -> Result<Header, CdrError> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.read_string()?,
        })
    }

    fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.write_string(&self.frame_id);
    }
}

/// `sensor_msgs/msg/LaserScan`: angles counter-clockwise about z with x forward (REP 103),
/// which is railcal's lidar frame; ranges in metres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LaserScan {
    /// Stamp of the first return.
    pub header: Header,
    /// Angle of the first return, rad.
    pub angle_min: f32,
    /// Angle of the last return, rad.
    pub angle_max: f32,
    /// Angle between returns, rad.
    pub angle_increment: f32,
    /// Time between returns, s (0 when the driver does not say).
    pub time_increment: f32,
    /// Time between scans, s.
    pub scan_time: f32,
    /// Shortest valid range, m.
    pub range_min: f32,
    /// Longest valid range, m.
    pub range_max: f32,
    /// Ranges, m (outside [range_min, range_max] or not finite: invalid).
    pub ranges: Vec<f32>,
    /// Intensities, parallel to `ranges`, or empty.
    pub intensities: Vec<f32>,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointState {
    /// When the state was measured.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions (m for prismatic joints), parallel to `name`.
    pub position: Vec<f64>,
    /// Velocities, parallel to `name` or empty.
    pub velocity: Vec<f64>,
    /// Efforts, parallel to `name` or empty.
    pub effort: Vec<f64>,
}

/// Type names as they appear in bags.
pub mod types {
    /// `sensor_msgs/msg/LaserScan`.
    pub const LASER_SCAN: &str = "sensor_msgs/msg/LaserScan";
    /// `sensor_msgs/msg/JointState`.
    pub const JOINT_STATE: &str = "sensor_msgs/msg/JointState";
    /// `std_msgs/msg/Float64`.
    pub const FLOAT64: &str = "std_msgs/msg/Float64";
    /// `std_msgs/msg/Float32`.
    pub const FLOAT32: &str = "std_msgs/msg/Float32";
    /// `sensor_msgs/msg/PointCloud2`.
    pub const POINT_CLOUD2: &str = "sensor_msgs/msg/PointCloud2";
}

impl LaserScan {
    /// Decodes a CDR message.
    ///
    /// # Errors
    /// A [`CdrError`] with the byte offset.
    pub fn decode(bytes: &[u8]) -> Result<LaserScan, CdrError> {
        let r = &mut CdrReader::new(bytes)?;
        Ok(LaserScan {
            header: Header::read(r)?,
            angle_min: r.read_f32()?,
            angle_max: r.read_f32()?,
            angle_increment: r.read_f32()?,
            time_increment: r.read_f32()?,
            scan_time: r.read_f32()?,
            range_min: r.read_f32()?,
            range_max: r.read_f32()?,
            ranges: r.read_f32_seq()?,
            intensities: r.read_f32_seq()?,
        })
    }

    /// Encodes as a CDR message.
    #[must_use]
    pub fn encode(&self, encoding: Encoding) -> Vec<u8> {
        let mut w = CdrWriter::new(encoding);
        self.header.write(&mut w);
        for v in [
            self.angle_min,
            self.angle_max,
            self.angle_increment,
            self.time_increment,
            self.scan_time,
            self.range_min,
            self.range_max,
        ] {
            w.write_f32(v);
        }
        for seq in [&self.ranges, &self.intensities] {
            w.write_count(seq.len());
            for &v in seq {
                w.write_f32(v);
            }
        }
        w.finish()
    }
}

impl JointState {
    /// Decodes a CDR message.
    ///
    /// # Errors
    /// A [`CdrError`] with the byte offset.
    pub fn decode(bytes: &[u8]) -> Result<JointState, CdrError> {
        let r = &mut CdrReader::new(bytes)?;
        Ok(JointState {
            header: Header::read(r)?,
            name: r.read_string_seq()?,
            position: r.read_f64_seq()?,
            velocity: r.read_f64_seq()?,
            effort: r.read_f64_seq()?,
        })
    }

    /// Encodes as a CDR message.
    #[must_use]
    pub fn encode(&self, encoding: Encoding) -> Vec<u8> {
        let mut w = CdrWriter::new(encoding);
        self.header.write(&mut w);
        w.write_count(self.name.len());
        for n in &self.name {
            w.write_string(n);
        }
        for seq in [&self.position, &self.velocity, &self.effort] {
            w.write_count(seq.len());
            for &v in seq {
                w.write_f64(v);
            }
        }
        w.finish()
    }
}

/// Decodes `std_msgs/msg/Float64`.
///
/// # Errors
/// A [`CdrError`].
pub fn decode_float64(bytes: &[u8]) -> Result<f64, CdrError> {
    CdrReader::new(bytes)?.read_f64()
}

/// Decodes `std_msgs/msg/Float32`.
///
/// # Errors
/// A [`CdrError`].
pub fn decode_float32(bytes: &[u8]) -> Result<f64, CdrError> {
    CdrReader::new(bytes)?.read_f32().map(f64::from)
}

/// Encodes `std_msgs/msg/Float64`.
#[must_use]
pub fn encode_float64(v: f64, encoding: Encoding) -> Vec<u8> {
    let mut w = CdrWriter::new(encoding);
    w.write_f64(v);
    w.finish()
}

/// One `sensor_msgs/msg/PointField`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointField {
    /// Field name (`x`, `intensity`, ...).
    pub name: String,
    /// Byte offset in a point.
    pub offset: u32,
    /// `datatype`: 6 UINT32, 7 FLOAT32, 8 FLOAT64 (others exist).
    pub datatype: u8,
    /// Elements.
    pub count: u32,
}

/// `PointField.datatype` of a `uint32`.
pub const POINT_FIELD_UINT32: u8 = 6;
/// `PointField.datatype` of a `float32`.
pub const POINT_FIELD_FLOAT32: u8 = 7;

/// `sensor_msgs/msg/PointCloud2` (unorganised: `height` 1).
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud2 {
    /// Stamp and frame of the cloud.
    pub header: Header,
    /// Rows (1: unorganised).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The layout of a point.
    pub fields: Vec<PointField>,
    /// Byte order of `data`.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points.
    pub data: Vec<u8>,
    /// No invalid (NaN) points.
    pub is_dense: bool,
}

impl PointCloud2 {
    /// Encodes as a CDR message.
    #[must_use]
    pub fn encode(&self, encoding: Encoding) -> Vec<u8> {
        let mut w = CdrWriter::new(encoding);
        self.header.write(&mut w);
        w.write_u32(self.height);
        w.write_u32(self.width);
        w.write_count(self.fields.len());
        for f in &self.fields {
            w.write_string(&f.name);
            w.write_u32(f.offset);
            w.write_u8(f.datatype);
            w.write_u32(f.count);
        }
        w.write_u8(u8::from(self.is_bigendian));
        w.write_u32(self.point_step);
        w.write_u32(self.row_step);
        w.write_count(self.data.len());
        w.write_bytes(&self.data);
        w.write_u8(u8::from(self.is_dense));
        w.finish()
    }

    /// Decodes a CDR message.
    ///
    /// # Errors
    /// A [`CdrError`] with the byte offset.
    pub fn decode(bytes: &[u8]) -> Result<PointCloud2, CdrError> {
        let r = &mut CdrReader::new(bytes)?;
        let header = Header::read(r)?;
        let height = r.read_u32()?;
        let width = r.read_u32()?;
        let n = r.read_count(13)?;
        let mut fields = Vec::with_capacity(n);
        for _ in 0..n {
            fields.push(PointField {
                name: r.read_string()?,
                offset: r.read_u32()?,
                datatype: r.read_u8()?,
                count: r.read_u32()?,
            });
        }
        let is_bigendian = r.read_u8()? != 0;
        let point_step = r.read_u32()?;
        let row_step = r.read_u32()?;
        let len = r.read_count(1)?;
        let data = (0..len)
            .map(|_| r.read_u8())
            .collect::<Result<Vec<u8>, _>>()?;
        let is_dense = r.read_u8()? != 0;
        Ok(PointCloud2 {
            header,
            height,
            width,
            fields,
            is_bigendian,
            point_step,
            row_step,
            data,
            is_dense,
        })
    }
}

const SEPARATOR: &str =
    "================================================================================\n";

const HEADER_DEF: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
const TIME_DEF: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";

/// The `ros2msg` schema text of a type railcal writes (the definition, then its
/// dependencies after separator lines, as rosbag2 stores them), or `None`.
#[must_use]
pub fn schema_text(type_name: &str) -> Option<String> {
    let with_header = |body: &str| format!("{body}{SEPARATOR}{HEADER_DEF}{SEPARATOR}{TIME_DEF}");
    Some(match type_name {
        types::LASER_SCAN => with_header(
            "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n\
             float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n\
             float32[] ranges\nfloat32[] intensities\n",
        ),
        types::JOINT_STATE => with_header(
            "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n\
             float64[] effort\n",
        ),
        types::FLOAT64 => "float64 data\n".to_owned(),
        types::POINT_CLOUD2 => format!(
            "{}{SEPARATOR}MSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\n\
             uint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n\
             string name\nuint32 offset\nuint8 datatype\nuint32 count\n",
            with_header(
                "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n\
                 bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n"
            )
        ),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laser_scan_and_joint_state_round_trip_in_every_encoding() {
        let scan = LaserScan {
            header: Header {
                stamp: Time {
                    sec: 12,
                    nanosec: 500,
                },
                frame_id: "laser".into(),
            },
            angle_min: -3.1,
            angle_max: 3.1,
            angle_increment: 0.0125,
            time_increment: 1e-4,
            scan_time: 0.1,
            range_min: 0.05,
            range_max: 12.0,
            ranges: vec![1.0, f32::INFINITY, 0.5],
            intensities: vec![10.0, 0.0, 3.0],
        };
        let joints = JointState {
            header: scan.header.clone(),
            name: vec!["rail".into(), "other".into()],
            position: vec![0.25, 1.0],
            velocity: vec![],
            effort: vec![0.0, 0.0],
        };
        for encoding in [
            Encoding::CDR_LE,
            Encoding {
                little_endian: false,
                max_align: 8,
            },
            Encoding {
                little_endian: true,
                max_align: 4,
            },
        ] {
            assert_eq!(LaserScan::decode(&scan.encode(encoding)), Ok(scan.clone()));
            assert_eq!(
                JointState::decode(&joints.encode(encoding)),
                Ok(joints.clone())
            );
            assert_eq!(decode_float64(&encode_float64(0.125, encoding)), Ok(0.125));
        }
    }

    #[test]
    fn a_known_laser_scan_header_layout() {
        // Header{stamp{1, 2}, "ab"} then angle_min: the string ends at body offset 15, so
        // the float32 after it is padded to 16.
        let scan = LaserScan {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "ab".into(),
            },
            angle_min: 1.0,
            ..LaserScan::default()
        };
        let b = scan.encode(Encoding::CDR_LE);
        assert_eq!(&b[..4], &[0, 1, 0, 0]);
        assert_eq!(&b[4..8], &1i32.to_le_bytes());
        assert_eq!(&b[8..12], &2u32.to_le_bytes());
        assert_eq!(&b[12..16], &3u32.to_le_bytes());
        assert_eq!(&b[16..19], b"ab\0");
        assert_eq!(b[19], 0, "padding");
        assert_eq!(&b[20..24], &1.0f32.to_le_bytes());
    }
}
