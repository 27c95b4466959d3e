//! rosbag2's sqlite3 storage (`.db3`, `rosbag2_storage_default_plugins`, the default
//! before ROS 2 Iron): the topics and messages of one database file, for [`super::bag`].
//!
//! | table | columns railcal reads | other columns, ignored |
//! |---|---|---|
//! | `topics` | `id` (integer), `name`, `type` (text), `serialization_format` (text, "cdr"; optional) | `offered_qos_profiles` (since Foxy), `type_description_hash` (since Jazzy) |
//! | `messages` | `topic_id` (integer, a `topics.id`), `timestamp` (integer, ns: the recorder's receive time), `data` (blob: the serialized message) | `id` |
//!
//! Newer bags also hold the tables `schema` (schema version, ROS distribution),
//! `metadata` (a copy of `metadata.yaml`) and `message_definitions`; none is needed, and
//! columns are found by name, so any version's layout is read. Rows are checked as they
//! are read: a value of the wrong type, a negative timestamp or a message of a topic the
//! `topics` table does not have is an error naming the table, the row (`rowid`, which is
//! the `id` column) and the column. Only the kept topics' message data is read; the other
//! topics are counted.

use std::borrow::Cow;
use std::path::Path;

use rusqlite::types::ValueRef;
use rusqlite::{Connection, MAIN_DB, OpenFlags, Row};

use super::bag::BagBuilder;

/// Reads the database file at `path` (read-only).
///
/// # Errors
/// Not an SQLite database, not a rosbag2 one (no `topics` or `messages` table, or a
/// column missing), or a bad row; see the module docs.
pub(super) fn read_file(path: &Path, out: &mut BagBuilder<'_>) -> Result<(), String> {
    let flags = OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX;
    let conn = Connection::open_with_flags(path, flags)
        .map_err(|e| format!("cannot open it as an SQLite database: {e}"))?;
    read(&conn, out)
}

/// Reads a database held in memory (a decompressed `.db3.zstd`).
///
/// # Errors
/// As [`read_file`].
pub(super) fn read_bytes(bytes: Vec<u8>, out: &mut BagBuilder<'_>) -> Result<(), String> {
    let mut conn = Connection::open_in_memory()
        .map_err(|e| format!("cannot open an in-memory SQLite database: {e}"))?;
    conn.deserialize_read_exact(MAIN_DB, &bytes[..], bytes.len(), true)
        .map_err(|e| format!("not an SQLite database: {e}"))?;
    read(&conn, out)
}

/// The topics and messages of an open database.
fn read(conn: &Connection, out: &mut BagBuilder<'_>) -> Result<(), String> {
    let tables = table_names(conn)?;
    for needed in ["topics", "messages"] {
        if !tables.iter().any(|t| t == needed) {
            return Err(format!(
                "no table {needed}: not a rosbag2 sqlite3 bag (its tables: {})",
                if tables.is_empty() {
                    "none".to_owned()
                } else {
                    tables.join(", ")
                }
            ));
        }
    }
    let topics = read_topics(conn, out)?;
    read_messages(conn, &topics, out)
}

/// The database's table names, sorted; the first read, so it also tells a file that is
/// not SQLite at all.
fn table_names(conn: &Connection) -> Result<Vec<String>, String> {
    let mut stmt = conn
        .prepare("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")
        .map_err(|e| format!("not an SQLite database: {e}"))?;
    let names = stmt
        .query_map([], |row| row.get::<_, String>(0))
        .and_then(Iterator::collect::<Result<Vec<_>, _>>)
        .map_err(|e| format!("not an SQLite database: {e}"))?;
    Ok(names)
}

/// The columns of `table`, in order.
fn columns(conn: &Connection, table: &str) -> Result<Vec<String>, String> {
    let stmt = conn
        .prepare(&format!("SELECT * FROM {table} LIMIT 0"))
        .map_err(|e| format!("table {table}: {e}"))?;
    Ok(stmt.column_names().map(str::to_owned).collect())
}

/// The index of `column` in `columns`, or an error naming the table.
fn column(columns: &[String], table: &str, column: &str) -> Result<usize, String> {
    columns.iter().position(|c| c == column).ok_or_else(|| {
        format!(
            "table {table} has no column {column} (its columns: {})",
            columns.join(", ")
        )
    })
}

/// SQLite's name for a value's storage class, for messages.
fn class(v: ValueRef<'_>) -> &'static str {
    match v {
        ValueRef::Null => "NULL",
        ValueRef::Integer(_) => "an integer",
        ValueRef::Real(_) => "a real",
        ValueRef::Text(_) => "text",
        ValueRef::Blob(_) => "a blob",
    }
}

/// A row's integer value.
fn integer(v: ValueRef<'_>, at: &str, col: &str) -> Result<i64, String> {
    match v {
        ValueRef::Integer(i) => Ok(i),
        other => Err(format!("{at}: {col} is {}, not an integer", class(other))),
    }
}

/// A row's text value.
fn text<'a>(v: ValueRef<'a>, at: &str, col: &str) -> Result<&'a str, String> {
    match v {
        ValueRef::Text(t) => {
            std::str::from_utf8(t).map_err(|e| format!("{at}: {col} is not UTF-8 text: {e}"))
        }
        other => Err(format!("{at}: {col} is {}, not text", class(other))),
    }
}

/// Column `i` of a row of `table`.
fn value<'r>(row: &'r Row<'_>, i: usize, table: &str) -> Result<ValueRef<'r>, String> {
    row.get_ref(i).map_err(|e| format!("table {table}: {e}"))
}

/// Runs `sql` on `table` and calls `each` with every row and where it is ("table T,
/// row N", N the row's `rowid`, which `sql` selects as column `rowid_at`).
fn each_row(
    conn: &Connection,
    table: &str,
    sql: &str,
    rowid_at: usize,
    mut each: impl FnMut(&Row<'_>, &str) -> Result<(), String>,
) -> Result<(), String> {
    let fail = |e: rusqlite::Error| format!("table {table}: {e}");
    let mut stmt = conn.prepare(sql).map_err(fail)?;
    let mut rows = stmt.query([]).map_err(fail)?;
    while let Some(row) = rows.next().map_err(fail)? {
        let rowid = integer(
            value(row, rowid_at, table)?,
            &format!("table {table}"),
            "rowid",
        )?;
        each(row, &format!("table {table}, row {rowid}"))?;
    }
    Ok(())
}

/// Reads the `topics` table into `out`; the builder index of each topic id.
fn read_topics(conn: &Connection, out: &mut BagBuilder<'_>) -> Result<Vec<(i64, usize)>, String> {
    let cols = columns(conn, "topics")?;
    // Column 0 is the rowid; the table's own columns follow.
    let id = column(&cols, "topics", "id")? + 1;
    let name = column(&cols, "topics", "name")? + 1;
    let type_col = column(&cols, "topics", "type")? + 1;
    let format = cols.iter().position(|c| c == "serialization_format");
    let mut topics = Vec::new();
    each_row(
        conn,
        "topics",
        "SELECT rowid, * FROM topics",
        0,
        |row, at| {
            let get = |i| value(row, i, "topics");
            let topic_id = integer(get(id)?, at, "id")?;
            let topic_name = text(get(name)?, at, "name")?;
            let type_name = text(get(type_col)?, at, "type")?;
            let encoding = match format {
                Some(f) => text(get(f + 1)?, at, "serialization_format")?,
                None => "",
            };
            if topics.iter().any(|&(t, _)| t == topic_id) {
                return Err(format!("{at}: id {topic_id} is used by an earlier row too"));
            }
            topics.push((topic_id, out.topic(topic_name, type_name, encoding)));
            Ok(())
        },
    )?;
    Ok(topics)
}

/// Reads the `messages` table: counts every topic's messages and keeps the kept topics'.
fn read_messages(
    conn: &Connection,
    topics: &[(i64, usize)],
    out: &mut BagBuilder<'_>,
) -> Result<(), String> {
    let cols = columns(conn, "messages")?;
    for c in ["topic_id", "timestamp", "data"] {
        column(&cols, "messages", c)?;
    }
    let index_of = |topic_id: i64, at: &str| {
        topics
            .iter()
            .find(|&&(t, _)| t == topic_id)
            .map(|&(_, i)| i)
            .ok_or_else(|| format!("{at}: topic_id {topic_id} is not in table topics"))
    };
    // Counts per topic id (the first row of each names a bad topic_id).
    let counts = "SELECT topic_id, COUNT(*), MIN(rowid) FROM messages GROUP BY topic_id";
    let mut kept_ids = Vec::new();
    each_row(conn, "messages", counts, 2, |row, at| {
        let topic_id = integer(value(row, 0, "messages")?, at, "topic_id")?;
        let count = integer(value(row, 1, "messages")?, at, "COUNT(*)")?;
        let index = index_of(topic_id, at)?;
        if out.keeps(index) {
            kept_ids.push(topic_id);
        } else {
            out.count_unread(index, usize::try_from(count).unwrap_or(0));
        }
        Ok(())
    })?;
    if kept_ids.is_empty() {
        return Ok(());
    }
    let ids: Vec<String> = kept_ids.iter().map(i64::to_string).collect();
    let kept = format!(
        "SELECT rowid, topic_id, timestamp, data FROM messages WHERE topic_id IN ({})",
        ids.join(", ")
    );
    each_row(conn, "messages", &kept, 0, |row, at| {
        let get = |i| value(row, i, "messages");
        let index = index_of(integer(get(1)?, at, "topic_id")?, at)?;
        let timestamp = integer(get(2)?, at, "timestamp")?;
        let log_time_ns = u64::try_from(timestamp)
            .map_err(|_| format!("{at}: timestamp {timestamp} is negative"))?;
        let data = match get(3)? {
            ValueRef::Blob(b) => b,
            other => return Err(format!("{at}: data is {}, not a blob", class(other))),
        };
        out.push(index, log_time_ns, Cow::Borrowed(data))
            .map_err(|e| format!("{at}: {e}"))
    })
}
