//! The messages of a rosbag2 recording (MCAP storage), by topic.
//!
//! `ros2 bag record` writes a folder holding `metadata.yaml` and one or more
//! `NAME_N.mcap` files (the storage plugin `rosbag2_storage_mcap`, the default since ROS 2
//! Iron); a single `.mcap` file is a bag too. Each MCAP channel is a topic; its schema's
//! name is the message type (`sensor_msgs/msg/LaserScan`) and its `message_encoding` is
//! "cdr". Messages are returned in log-time order (the time the recorder received them,
//! nanoseconds). sqlite3 storage (`.db3`, the default before Iron) is recognised and refused
//! with the command that converts it.

use std::path::{Path, PathBuf};

/// Why a bag could not be read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct BagError {
    /// The bag, as given.
    pub path: String,
    /// What is wrong.
    pub message: String,
}

/// A topic of the bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    /// The topic name, e.g. `/scan`.
    pub name: String,
    /// Its message type, e.g. `sensor_msgs/msg/LaserScan` (empty without a schema).
    pub type_name: String,
    /// The channel's message encoding (`cdr` for ROS 2).
    pub encoding: String,
    /// Messages recorded on it.
    pub count: usize,
}

/// One message of a kept topic.
#[derive(Debug, Clone, PartialEq)]
pub struct BagMessage {
    /// Index into [`Bag::topics`].
    pub topic: usize,
    /// When the recorder received it, ns.
    pub log_time_ns: u64,
    /// The serialized message.
    pub data: Vec<u8>,
}

/// What a bag holds: every topic, and the messages of the topics asked for.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Bag {
    /// All topics, sorted by name.
    pub topics: Vec<TopicInfo>,
    /// Messages of the kept topics, in log-time order.
    pub messages: Vec<BagMessage>,
}

impl Bag {
    /// The index of topic `name`.
    #[must_use]
    pub fn topic(&self, name: &str) -> Option<usize> {
        self.topics.iter().position(|t| t.name == name)
    }

    /// The topics, one per line (`/scan  sensor_msgs/msg/LaserScan  1200 messages`), to show
    /// what a bag holds when a topic asked for is not in it.
    #[must_use]
    pub fn describe_topics(&self) -> String {
        if self.topics.is_empty() {
            return "  (no topics)".to_owned();
        }
        self.topics
            .iter()
            .map(|t| {
                format!(
                    "  {}  {}  {} message{}",
                    t.name,
                    if t.type_name.is_empty() {
                        "(no schema)"
                    } else {
                        &t.type_name
                    },
                    t.count,
                    if t.count == 1 { "" } else { "s" }
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// The MCAP files of a bag: the file itself, or a folder's `*.mcap` in name order.
fn mcap_files(path: &Path) -> Result<Vec<PathBuf>, String> {
    let is_db3 = |p: &Path| p.extension().is_some_and(|e| e == "db3");
    let refuse_db3 = || {
        format!(
            "sqlite3 storage (.db3) is not read by railcal; convert the bag to MCAP first: \
             `ros2 bag convert -i {} -o out.yaml` with out.yaml holding \
             `output_bags: [{{uri: converted, storage_id: mcap}}]`",
            path.display()
        )
    };
    if path.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(|e| format!("cannot list the bag folder: {e}"))?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .collect();
        files.sort();
        let mcap: Vec<PathBuf> = files
            .iter()
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .cloned()
            .collect();
        if mcap.is_empty() {
            if files.iter().any(|p| is_db3(p)) {
                return Err(refuse_db3());
            }
            return Err("no .mcap file in the bag folder".to_owned());
        }
        Ok(mcap)
    } else if is_db3(path) {
        Err(refuse_db3())
    } else {
        Ok(vec![path.to_path_buf()])
    }
}

/// Reads a bag: every topic with its type and count, and the messages of `keep` topics.
///
/// # Errors
/// A [`BagError`] naming the bag: unreadable, not MCAP, corrupt (with the MCAP reader's
/// reason), or sqlite3 storage.
pub fn read_bag(path: &Path, keep: &[&str]) -> Result<Bag, BagError> {
    let err = |message: String| BagError {
        path: path.display().to_string(),
        message,
    };
    let mut topics: Vec<TopicInfo> = Vec::new();
    let mut messages = Vec::new();
    for file in mcap_files(path).map_err(err)? {
        let bytes = std::fs::read(&file)
            .map_err(|e| err(format!("cannot read {}: {e}", file.display())))?;
        let stream = mcap::MessageStream::new(&bytes)
            .map_err(|e| err(format!("{}: not an MCAP file: {e}", file.display())))?;
        for m in stream {
            let m = m.map_err(|e| err(format!("{}: corrupt MCAP: {e}", file.display())))?;
            let name = &m.channel.topic;
            let index = match topics.iter().position(|t| &t.name == name) {
                Some(i) => i,
                None => {
                    topics.push(TopicInfo {
                        name: name.clone(),
                        type_name: m
                            .channel
                            .schema
                            .as_ref()
                            .map(|s| s.name.clone())
                            .unwrap_or_default(),
                        encoding: m.channel.message_encoding.clone(),
                        count: 0,
                    });
                    topics.len() - 1
                }
            };
            topics[index].count += 1;
            if keep.contains(&name.as_str()) {
                messages.push(BagMessage {
                    topic: index,
                    log_time_ns: m.log_time,
                    data: m.data.into_owned(),
                });
            }
        }
    }
    // Sort topics by name and renumber the messages' topic indices.
    let mut order: Vec<usize> = (0..topics.len()).collect();
    order.sort_by(|&a, &b| topics[a].name.cmp(&topics[b].name));
    let mut new_index = vec![0; topics.len()];
    for (new, &old) in order.iter().enumerate() {
        new_index[old] = new;
    }
    let topics: Vec<TopicInfo> = order.iter().map(|&i| topics[i].clone()).collect();
    for m in &mut messages {
        m.topic = new_index[m.topic];
    }
    messages.sort_by_key(|m| m.log_time_ns);
    Ok(Bag { topics, messages })
}

/// Writes messages as an MCAP bag (the layout `ros2 bag record` writes: one channel per
/// topic, `ros2msg` schemas, `cdr` encoding, zstd-compressed chunks). For tests, tools and
/// [`super::pointcloud`].
///
/// # Errors
/// The MCAP writer's error (as text) or the OS error.
pub fn write_mcap<W: std::io::Write + std::io::Seek>(
    out: W,
    topics: &[(&str, &str)],
    messages: &[(usize, u64, Vec<u8>)],
) -> Result<(), String> {
    let mut w = mcap::Writer::new(out).map_err(|e| e.to_string())?;
    let mut channels = Vec::with_capacity(topics.len());
    for (topic, type_name) in topics {
        let schema = super::msgs::schema_text(type_name).unwrap_or_default();
        let schema_id = w
            .add_schema(type_name, "ros2msg", schema.as_bytes())
            .map_err(|e| e.to_string())?;
        let channel = w
            .add_channel(schema_id, topic, "cdr", &std::collections::BTreeMap::new())
            .map_err(|e| e.to_string())?;
        channels.push(channel);
    }
    for (seq, (topic, log_time_ns, data)) in messages.iter().enumerate() {
        let channel_id = *channels
            .get(*topic)
            .ok_or_else(|| format!("message {seq}: no topic {topic}"))?;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: u32::try_from(seq).unwrap_or(u32::MAX),
                log_time: *log_time_ns,
                publish_time: *log_time_ns,
            },
            data,
        )
        .map_err(|e| e.to_string())?;
    }
    w.finish().map_err(|e| e.to_string())?;
    Ok(())
}
