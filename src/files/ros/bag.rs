//! The messages of a rosbag2 recording, by topic, from either storage.
//!
//! `ros2 bag record` writes a folder holding `metadata.yaml` and one or more storage files:
//! `NAME_N.mcap` (the plugin `rosbag2_storage_mcap`, the default since ROS 2 Iron) or
//! `NAME_N.db3` (sqlite3, the default before Iron; [`super::sqlite`]). A single `.mcap` or
//! `.db3` file is a bag too. Every storage file of a folder is read (`metadata.yaml` itself
//! is not needed); messages are returned in log-time order (the time the recorder received
//! them, nanoseconds), whichever file they came from.
//!
//! MCAP: each channel is a topic; its schema's name is the message type
//! (`sensor_msgs/msg/LaserScan`) and its `message_encoding` is "cdr".
//!
//! Compression (`ros2 bag record --compression-format zstd`): with `--compression-mode
//! file` each storage file is one zstd frame (`NAME_N.db3.zstd`, `NAME_N.mcap.zstd`), read
//! whole into memory; with `--compression-mode message` each message's data is a zstd frame,
//! told from CDR by its magic number (`28 B5 2F FD`; CDR starts with a zero byte). MCAP's
//! own chunk compression is the MCAP reader's business.

use std::borrow::Cow;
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

/// How a storage file holds its messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Storage {
    Mcap,
    Sqlite3,
}

/// The first bytes of a zstd frame (RFC 8878, section 3.1.1: magic number 0xFD2FB528,
/// little-endian).
const ZSTD_MAGIC: [u8; 4] = [0x28, 0xB5, 0x2F, 0xFD];

/// The storage of a file by its name: `.mcap` or `.db3`, optionally followed by `.zstd`
/// (file compression); `None` for anything else.
fn storage_of(path: &Path) -> Option<(Storage, bool)> {
    let name = path.file_name()?.to_str()?;
    let (name, compressed) = match name.strip_suffix(".zstd") {
        Some(inner) => (inner, true),
        None => (name, false),
    };
    let storage = if name.ends_with(".mcap") {
        Storage::Mcap
    } else if name.ends_with(".db3") {
        Storage::Sqlite3
    } else {
        return None;
    };
    Some((storage, compressed))
}

/// The storage files of a bag: the file itself (MCAP unless its name says `.db3`), or a
/// folder's `.mcap` and `.db3` files (compressed or not) in name order.
fn storage_files(path: &Path) -> Result<Vec<(PathBuf, Storage, bool)>, String> {
    if !path.is_dir() {
        let (storage, compressed) = storage_of(path).unwrap_or((Storage::Mcap, false));
        return Ok(vec![(path.to_path_buf(), storage, compressed)]);
    }
    let mut files: Vec<(PathBuf, Storage, bool)> = std::fs::read_dir(path)
        .map_err(|e| format!("cannot list the bag folder: {e}"))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter_map(|p| storage_of(&p).map(|(s, c)| (p, s, c)))
        .collect();
    if files.is_empty() {
        return Err("no .mcap or .db3 file in the bag folder".to_owned());
    }
    files.sort();
    Ok(files)
}

/// A bag being read: topics as they are met, the kept topics' messages.
pub(super) struct BagBuilder<'k> {
    keep: &'k [&'k str],
    topics: Vec<TopicInfo>,
    messages: Vec<BagMessage>,
}

impl<'k> BagBuilder<'k> {
    fn new(keep: &'k [&'k str]) -> Self {
        BagBuilder {
            keep,
            topics: Vec::new(),
            messages: Vec::new(),
        }
    }

    /// The index of topic `name`, added with its type and encoding when new.
    pub(super) fn topic(&mut self, name: &str, type_name: &str, encoding: &str) -> usize {
        if let Some(i) = self.topics.iter().position(|t| t.name == name) {
            return i;
        }
        self.topics.push(TopicInfo {
            name: name.to_owned(),
            type_name: type_name.to_owned(),
            encoding: encoding.to_owned(),
            count: 0,
        });
        self.topics.len() - 1
    }

    /// Whether the messages of topic `index` are kept.
    pub(super) fn keeps(&self, index: usize) -> bool {
        self.topics
            .get(index)
            .is_some_and(|t| self.keep.contains(&t.name.as_str()))
    }

    /// Counts `n` messages of topic `index` that are not kept (their data is not read).
    pub(super) fn count_unread(&mut self, index: usize, n: usize) {
        if let Some(t) = self.topics.get_mut(index) {
            t.count += n;
        }
    }

    /// Counts a message of topic `index` and keeps it when its topic is kept; data
    /// compressed by rosbag2 (message mode) is decompressed.
    ///
    /// # Errors
    /// The zstd decoder's reason, for the caller to place.
    pub(super) fn push(
        &mut self,
        index: usize,
        log_time_ns: u64,
        data: Cow<'_, [u8]>,
    ) -> Result<(), String> {
        self.count_unread(index, 1);
        if !self.keeps(index) {
            return Ok(());
        }
        let data = if data.starts_with(&ZSTD_MAGIC) {
            zstd::decode_all(&data[..])
                .map_err(|e| format!("its zstd-compressed data does not decompress: {e}"))?
        } else {
            data.into_owned()
        };
        self.messages.push(BagMessage {
            topic: index,
            log_time_ns,
            data,
        });
        Ok(())
    }

    /// The bag: topics sorted by name, messages in log-time order (stable, so messages
    /// with one time keep the order they were read in).
    fn finish(self) -> Bag {
        let BagBuilder {
            topics,
            mut messages,
            ..
        } = self;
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
        Bag { topics, messages }
    }
}

/// The messages of one MCAP file's bytes.
fn read_mcap(bytes: &[u8], out: &mut BagBuilder<'_>) -> Result<(), String> {
    let stream = mcap::MessageStream::new(bytes).map_err(|e| format!("not an MCAP file: {e}"))?;
    for (seq, m) in stream.enumerate() {
        let m = m.map_err(|e| format!("corrupt MCAP: {e}"))?;
        let type_name = m.channel.schema.as_ref().map_or("", |s| s.name.as_str());
        let index = out.topic(&m.channel.topic, type_name, &m.channel.message_encoding);
        out.push(index, m.log_time, m.data)
            .map_err(|e| format!("message {seq} (topic {}): {e}", m.channel.topic))?;
    }
    Ok(())
}

/// Reads a bag: every topic with its type and count, and the messages of `keep` topics.
///
/// # Errors
/// A [`BagError`] naming the bag and the storage file: unreadable, not MCAP or not a
/// rosbag2 sqlite3 database, corrupt (with the reader's reason, and for sqlite3 the table
/// and row), or compressed data that does not decompress.
pub fn read_bag(path: &Path, keep: &[&str]) -> Result<Bag, BagError> {
    let err = |message: String| BagError {
        path: path.display().to_string(),
        message,
    };
    let mut out = BagBuilder::new(keep);
    for (file, storage, compressed) in storage_files(path).map_err(err)? {
        // A folder's file is named after the folder; a file given alone is named once.
        let in_file = |e: String| match file.as_path() == path {
            true => err(e),
            false => err(format!("{}: {e}", file.display())),
        };
        let read = || {
            let bytes = std::fs::read(&file).map_err(|e| format!("cannot read it: {e}"))?;
            if compressed {
                zstd::decode_all(&bytes[..])
                    .map_err(|e| format!("does not decompress (zstd file compression): {e}"))
            } else {
                Ok(bytes)
            }
        };
        match (storage, compressed) {
            (Storage::Mcap, _) => read_mcap(&read().map_err(in_file)?, &mut out),
            (Storage::Sqlite3, false) => super::sqlite::read_file(&file, &mut out),
            (Storage::Sqlite3, true) => {
                super::sqlite::read_bytes(read().map_err(in_file)?, &mut out)
            }
        }
        .map_err(in_file)?;
    }
    Ok(out.finish())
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
