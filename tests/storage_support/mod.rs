//! Helpers of the storage-fault tests (`storage_faults.rs`): a size-limited tmpfs the test
//! mounts itself (unmounted when dropped), read-only remounts, filling it up, and the roles of a
//! learner-process run on it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// A tmpfs mounted at a folder of the test's own; unmounted and removed when dropped.
pub struct Tmpfs {
    pub path: PathBuf,
}

impl Tmpfs {
    /// Mount a tmpfs of `mib` MiB at `path`, or why this machine cannot (not root, no mount).
    pub fn mount(path: &Path, mib: u64) -> Result<Tmpfs, String> {
        std::fs::create_dir_all(path).map_err(|e| format!("create {}: {e}", path.display()))?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs"])
            .arg(path)
            .output()
            .map_err(|e| format!("cannot run mount: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "cannot mount a tmpfs (root and CAP_SYS_ADMIN needed): {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        Ok(Tmpfs {
            path: path.to_path_buf(),
        })
    }

    /// Remount with `options` (`ro`, `rw`, `size=64m`).
    pub fn remount(&self, options: &str) {
        let status = Command::new("mount")
            .args(["-o", &format!("remount,{options}")])
            .arg(&self.path)
            .status()
            .unwrap();
        assert!(
            status.success(),
            "remount {options} {}",
            self.path.display()
        );
    }

    /// Bytes free on it.
    pub fn available(&self) -> u64 {
        let out = Command::new("df")
            .args(["-B1", "--output=avail"])
            .arg(&self.path)
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .nth(1)
            .and_then(|l| l.trim().parse().ok())
            .expect("df prints the free bytes")
    }

    /// Fill it with `filler` until `leave` bytes are free (or none, if the run writing beside
    /// it takes them first).
    pub fn fill_leaving(&self, leave: u64) -> PathBuf {
        let filler = self.path.join("filler");
        let size = self.available().saturating_sub(leave);
        let f = std::fs::File::create(&filler).unwrap();
        use std::io::Write;
        let mut w = std::io::BufWriter::new(f);
        let chunk = vec![0x5au8; 1 << 20];
        let mut left = size;
        while left > 0 {
            let n = left.min(chunk.len() as u64) as usize;
            match w.write_all(&chunk[..n]) {
                Err(e) if e.kind() == std::io::ErrorKind::StorageFull => return filler,
                r => r.unwrap(),
            }
            left -= n as u64;
        }
        match w.flush() {
            Err(e) if e.kind() == std::io::ErrorKind::StorageFull => {}
            r => r.unwrap(),
        }
        filler
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.path).status();
        let _ = std::fs::remove_dir(&self.path);
    }
}

/// Total bytes of the files under `dir`.
pub fn du(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .filter_map(Result::ok)
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => du(&e.path()),
            _ => e.metadata().map_or(0, |m| m.len()),
        })
        .sum()
}

/// Run `cmd args`, its stdout, or why it failed.
pub fn sh(cmd: &str, args: &[&str]) -> Result<String, String> {
    let out = Command::new(cmd)
        .args(args)
        .output()
        .map_err(|e| format!("cannot run {cmd}: {e}"))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        return Err(format!(
            "{cmd} {}: {}",
            args.join(" "),
            stderr.lines().next().unwrap_or("").trim()
        ));
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// An ext4 file system on a loop device behind device-mapper's `flakey` target, as file systems
/// are crash-tested: [`Flakey::crash`] drops every write not yet on the device (what a power
/// loss does to the page cache) and mounts it again. Torn down when dropped.
pub struct Flakey {
    pub path: PathBuf,
    image: PathBuf,
    loop_dev: String,
    name: String,
    sectors: String,
}

impl Flakey {
    /// Set it up at `path` (a 512 MiB sparse image beside it), or why this machine cannot.
    pub fn mount(path: &Path) -> Result<Flakey, String> {
        if !Path::new("/dev/mapper/control").exists() {
            return Err("no device-mapper in this kernel (/dev/mapper/control is missing)".into());
        }
        let targets = sh("dmsetup", &["targets"])?;
        if !targets.lines().any(|l| l.starts_with("flakey")) {
            return Err(format!("device-mapper has no `flakey` target: {targets}"));
        }
        std::fs::create_dir_all(path).map_err(|e| e.to_string())?;
        let image = path.with_extension("img");
        sh("truncate", &["-s", "512M", image.to_str().unwrap()])?;
        let loop_dev = sh("losetup", &["-f", "--show", image.to_str().unwrap()])?;
        let sectors = sh("blockdev", &["--getsz", &loop_dev])?;
        let name = format!("skild-flakey-{}", std::process::id());
        let fs = Flakey {
            path: path.to_path_buf(),
            image,
            loop_dev,
            name,
            sectors,
        };
        fs.table("180 0")?;
        sh("mkfs.ext4", &["-q", &fs.device()])?;
        sh("mount", &[&fs.device(), fs.path.to_str().unwrap()])?;
        Ok(fs)
    }

    fn device(&self) -> String {
        format!("/dev/mapper/{}", self.name)
    }

    /// Load `0 <sectors> flakey <loop> 0 <up s> <down s> [features]` (created the first time):
    /// `180 0` lets every write through, `0 180 1 drop_writes` drops them all (xfstests' tables).
    fn table(&self, rest: &str) -> Result<(), String> {
        let table = format!("0 {} flakey {} 0 {rest}", self.sectors, self.loop_dev);
        if Path::new(&self.device()).exists() {
            sh("dmsetup", &["suspend", &self.name])?;
            sh("dmsetup", &["load", &self.name, "--table", &table])?;
            sh("dmsetup", &["resume", &self.name])?;
        } else {
            sh("dmsetup", &["create", &self.name, "--table", &table])?;
        }
        Ok(())
    }

    /// The machine loses power: from now on every write is dropped, including what the page
    /// cache still holds; unmount (its writes are dropped too), let writes through again and
    /// mount (the journal recovers what was flushed).
    pub fn crash(&self) {
        self.table("0 180 1 drop_writes").unwrap();
        sh("umount", &[self.path.to_str().unwrap()]).unwrap();
        self.table("180 0").unwrap();
        sh("mount", &[&self.device(), self.path.to_str().unwrap()]).unwrap();
    }
}

impl Drop for Flakey {
    fn drop(&mut self) {
        let _ = sh("umount", &[self.path.to_str().unwrap()]);
        let _ = sh("dmsetup", &["remove", &self.name]);
        let _ = sh("losetup", &["-d", &self.loop_dev]);
        let _ = std::fs::remove_file(&self.image);
        let _ = std::fs::remove_dir(&self.path);
    }
}
