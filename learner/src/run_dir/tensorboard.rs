//! TensorBoard event files written by hand: TFRecord framing around `Event` protobuf messages.
//!
//! A record is `len: u64 LE`, `masked_crc32c(len bytes): u32 LE`, `data`, `masked_crc32c(data): u32
//! LE`. The first event of a file carries `file_version = "brain.Event:2"`; each later one a
//! `Summary` of `simple_value` scalars. Field numbers follow TensorFlow's `event.proto` and
//! `summary.proto` (only the fields we write). The reader checks both CRCs of every record; it
//! exists for tests and for tools that want the scalars back without TensorBoard.

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use prost::Message;

use super::error::{io_err, Result, RunDirError};

/// The version string TensorBoard expects in the first event of a file.
pub const FILE_VERSION: &str = "brain.Event:2";

/// `tensorflow.Event` (the fields skild writes).
#[derive(Clone, PartialEq, prost::Message)]
pub struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// Global step; skild uses env steps.
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// What the event carries.
    #[prost(oneof = "EventWhat", tags = "3, 5")]
    pub what: Option<EventWhat>,
}

/// The `what` oneof of `tensorflow.Event`.
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum EventWhat {
    /// The file's format version (first event only).
    #[prost(string, tag = "3")]
    FileVersion(String),
    /// Scalars logged at this step.
    #[prost(message, tag = "5")]
    Summary(Summary),
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Summary {
    /// One entry per scalar.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value` with the `simple_value` member of its oneof.
#[derive(Clone, PartialEq, prost::Message)]
pub struct SummaryValue {
    /// The metric name, e.g. `charts/SPS`.
    #[prost(string, tag = "1")]
    pub tag: String,
    /// The scalar (TensorBoard stores scalars as f32).
    #[prost(float, tag = "2")]
    pub simple_value: f32,
}

/// TFRecord's CRC mask: rotate right by 15 and add a constant, so a CRC of data that contains
/// CRCs stays well distributed.
pub fn masked_crc32c(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Appends events to one `events.out.tfevents.*` file.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Create a new event file in `dir` (a new file per writer, as TensorBoard expects) and write the
    /// `file_version` event.
    pub fn create(dir: &Path, wall_time: f64) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(io_err("create", dir))?;
        let host = std::env::var("HOSTNAME")
            .ok()
            .filter(|h| !h.is_empty() && !h.contains('/'));
        let base = format!(
            "events.out.tfevents.{}.{}.{}",
            wall_time as u64,
            host.unwrap_or_else(|| "skild".into()),
            std::process::id()
        );
        // A resumed run in the same second and process gets a fresh suffix instead of clobbering.
        let mut path = dir.join(&base);
        let mut n = 1;
        while path.exists() {
            path = dir.join(format!("{base}.{n}"));
            n += 1;
        }
        let file = File::create(&path).map_err(io_err("create", &path))?;
        let mut writer = EventWriter {
            path,
            out: BufWriter::new(file),
        };
        writer.write_event(&Event {
            wall_time,
            step: 0,
            what: Some(EventWhat::FileVersion(FILE_VERSION.into())),
        })?;
        Ok(writer)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Write one event of scalars at `step`.
    pub fn write_scalars(
        &mut self,
        step: u64,
        wall_time: f64,
        scalars: &[(&str, f64)],
    ) -> Result<()> {
        let value = scalars
            .iter()
            .map(|(tag, v)| SummaryValue {
                tag: (*tag).to_string(),
                simple_value: *v as f32,
            })
            .collect();
        self.write_event(&Event {
            wall_time,
            step: step.min(i64::MAX as u64) as i64,
            what: Some(EventWhat::Summary(Summary { value })),
        })
    }

    /// Frame and write one event.
    pub fn write_event(&mut self, event: &Event) -> Result<()> {
        let data = event.encode_to_vec();
        let len = (data.len() as u64).to_le_bytes();
        let mut record = Vec::with_capacity(data.len() + 16);
        record.extend_from_slice(&len);
        record.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
        record.extend_from_slice(&data);
        record.extend_from_slice(&masked_crc32c(&data).to_le_bytes());
        self.out
            .write_all(&record)
            .map_err(io_err("write", &self.path))
    }

    /// Push buffered events to the OS so a running TensorBoard sees them.
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(io_err("flush", &self.path))
    }
}

/// Read every event of a file, checking both CRCs of each record; the error names the byte
/// offset of the first bad record.
pub fn read_events(path: &Path) -> Result<Vec<Event>> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(io_err("read", path))?;
    let bad = |offset: usize, why: String| RunDirError::EventFile {
        path: path.to_path_buf(),
        offset: offset as u64,
        why,
    };
    let mut events = Vec::new();
    let mut at = 0usize;
    while at < bytes.len() {
        let header = bytes.get(at..at + 12).ok_or_else(|| {
            bad(
                at,
                format!("truncated record header ({} bytes left)", bytes.len() - at),
            )
        })?;
        let (len_bytes, len_crc) = header.split_at(8);
        if masked_crc32c(len_bytes).to_le_bytes() != len_crc {
            return Err(bad(at, "length CRC mismatch".into()));
        }
        let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes")) as usize;
        let data_start = at + 12;
        let data = data_start
            .checked_add(len)
            .and_then(|end| bytes.get(data_start..end))
            .ok_or_else(|| {
                bad(
                    at,
                    format!("record of {len} bytes runs past the end of the file"),
                )
            })?;
        let data_crc = bytes
            .get(data_start + len..data_start + len + 4)
            .ok_or_else(|| bad(at, "truncated data CRC".into()))?;
        if masked_crc32c(data).to_le_bytes() != data_crc {
            return Err(bad(at, "data CRC mismatch".into()));
        }
        let event =
            Event::decode(data).map_err(|e| bad(at, format!("not an Event message: {e}")))?;
        events.push(event);
        at = data_start + len + 4;
    }
    Ok(events)
}

/// The scalars of an event file as `(tag, step, value)`, in file order.
pub fn read_scalars(path: &Path) -> Result<Vec<(String, u64, f32)>> {
    let mut out = Vec::new();
    for event in read_events(path)? {
        if let Some(EventWhat::Summary(summary)) = event.what {
            for v in summary.value {
                out.push((v.tag, event.step.max(0) as u64, v.simple_value));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_dir::test_dir::TestDir;

    #[test]
    fn masked_crc_matches_tensorflow_for_empty_input() {
        // TensorFlow's masked CRC of b"" (crc32c 0) is the mask delta itself.
        assert_eq!(masked_crc32c(b""), 0xa282_ead8);
        // crc32c("123456789") = 0xE3069283, the standard check value.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
    }

    #[test]
    fn events_round_trip_and_a_flipped_byte_is_caught() {
        let dir = TestDir::new("tb_round_trip");
        let mut w = EventWriter::create(dir.path(), 1_700_000_000.5).unwrap();
        w.write_scalars(
            10,
            1_700_000_001.0,
            &[("charts/SPS", 123.5), ("losses/dynamics", 0.25)],
        )
        .unwrap();
        w.write_scalars(20, 1_700_000_002.0, &[("charts/SPS", 130.0)])
            .unwrap();
        w.flush().unwrap();
        let path = w.path().to_path_buf();
        assert!(path
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .starts_with("events.out.tfevents."));

        let events = read_events(&path).unwrap();
        assert_eq!(events.len(), 3);
        assert_eq!(
            events[0].what,
            Some(EventWhat::FileVersion(FILE_VERSION.into()))
        );
        assert_eq!(events[0].wall_time, 1_700_000_000.5);
        let scalars = read_scalars(&path).unwrap();
        assert_eq!(
            scalars,
            vec![
                ("charts/SPS".to_string(), 10, 123.5),
                ("losses/dynamics".to_string(), 10, 0.25),
                ("charts/SPS".to_string(), 20, 130.0)
            ]
        );

        let mut bytes = std::fs::read(&path).unwrap();
        let last = bytes.len() - 6; // inside the last record's data
        bytes[last] ^= 0x40;
        std::fs::write(&path, &bytes).unwrap();
        let err = read_events(&path).unwrap_err().to_string();
        assert!(err.contains("data CRC mismatch"), "{err}");

        bytes.truncate(bytes.len() - 3);
        std::fs::write(&path, &bytes).unwrap();
        let err = read_events(&path).unwrap_err().to_string();
        assert!(err.contains("truncated data CRC"), "{err}");
    }
}
