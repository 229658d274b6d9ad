//! A digest of every file of a checkpoint, so that a truncated or bit-flipped file is found
//! before anything of it is loaded. `digests.txt` holds one line per file, `<crc32c, 8 hex>
//! <length> <name>`, sorted by name, then `manifest <crc32c of the lines above>` so a damaged
//! manifest is found too. CRC-32C finds every flip of up to 3 bits and every burst up to 32
//! bits; it guards against storage faults, not against someone forging a checkpoint.

use std::fs::File;
use std::io::{Read, Write};
use std::path::Path;

use super::error::{io_err, Result, RunDirError};

/// The digest manifest of a checkpoint folder.
pub const DIGESTS_FILE: &str = "digests.txt";

/// Length and CRC-32C of one file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct FileDigest {
    pub name: String,
    pub len: u64,
    pub crc: u32,
}

/// A writer that digests what passes through it.
pub(crate) struct Digesting<W> {
    inner: W,
    len: u64,
    crc: u32,
}

impl<W: Write> Digesting<W> {
    pub fn new(inner: W) -> Self {
        Digesting {
            inner,
            len: 0,
            crc: 0,
        }
    }

    /// The inner writer and (length, CRC-32C) of everything written.
    pub fn finish(self) -> (W, u64, u32) {
        (self.inner, self.len, self.crc)
    }
}

impl<W: Write> Write for Digesting<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.crc = crc32c::crc32c_append(self.crc, &buf[..n]);
        self.len += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// The manifest text of `files` (any order).
pub(crate) fn render(files: &[FileDigest]) -> String {
    let mut files = files.to_vec();
    files.sort_by(|a, b| a.name.cmp(&b.name));
    let mut text = String::new();
    for f in &files {
        text.push_str(&format!("{:08x} {} {}\n", f.crc, f.len, f.name));
    }
    let crc = crc32c::crc32c(text.as_bytes());
    text.push_str(&format!("manifest {crc:08x}\n"));
    text
}

fn damaged(path: &Path, why: impl Into<String>) -> RunDirError {
    RunDirError::Damaged {
        path: path.to_path_buf(),
        why: why.into(),
    }
}

/// Parse the manifest at `path`: the files it lists, or why it is damaged.
pub(crate) fn parse(path: &Path) -> Result<Vec<FileDigest>> {
    let text = std::fs::read(path).map_err(io_err("read", path))?;
    let text = String::from_utf8(text).map_err(|_| damaged(path, "not UTF-8"))?;
    let body_end = text.trim_end_matches('\n').rfind('\n').map_or(0, |i| i + 1);
    let (body, trailer) = text.split_at(body_end);
    let want = trailer
        .trim_end()
        .strip_prefix("manifest ")
        .and_then(|h| u32::from_str_radix(h, 16).ok())
        .ok_or_else(|| damaged(path, "no `manifest <crc32c>` last line (truncated?)"))?;
    let got = crc32c::crc32c(body.as_bytes());
    if got != want {
        return Err(damaged(
            path,
            format!("its lines have CRC-32C {got:08x}, its last line says {want:08x}"),
        ));
    }
    body.lines()
        .enumerate()
        .map(|(i, line)| {
            let mut parts = line.splitn(3, ' ');
            let crc = parts.next().and_then(|h| u32::from_str_radix(h, 16).ok());
            let len = parts.next().and_then(|l| l.parse().ok());
            match (crc, len, parts.next()) {
                (Some(crc), Some(len), Some(name)) if !name.contains('/') => Ok(FileDigest {
                    name: name.to_string(),
                    len,
                    crc,
                }),
                _ => Err(damaged(path, format!("line {}: {line:?}", i + 1))),
            }
        })
        .collect()
}

/// The digest of `file` (at `path`, listed as `name`), read whole (nothing is kept).
pub(crate) fn digest_of(mut file: File, path: &Path, name: &str) -> Result<FileDigest> {
    let (mut len, mut crc) = (0u64, 0u32);
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).map_err(io_err("read", path))?;
        if n == 0 {
            break;
        }
        crc = crc32c::crc32c_append(crc, &buf[..n]);
        len += n as u64;
    }
    Ok(FileDigest {
        name: name.to_string(),
        len,
        crc,
    })
}

/// Check one file of `folder` against its digest: the whole file is read, nothing is kept.
pub(crate) fn check(folder: &Path, want: &FileDigest) -> Result<()> {
    let path = folder.join(&want.name);
    let file = match File::open(&path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(damaged(&path, format!("missing; {DIGESTS_FILE} lists it")))
        }
        Err(e) => return Err(io_err("open", &path)(e)),
    };
    let FileDigest { len, crc, .. } = digest_of(file, &path, &want.name)?;
    if len != want.len {
        return Err(damaged(
            &path,
            format!("{len} bytes, {DIGESTS_FILE} says {} (truncated?)", want.len),
        ));
    }
    if crc != want.crc {
        return Err(damaged(
            &path,
            format!(
                "CRC-32C {crc:08x}, {DIGESTS_FILE} says {:08x} (flipped bits)",
                want.crc
            ),
        ));
    }
    Ok(())
}
