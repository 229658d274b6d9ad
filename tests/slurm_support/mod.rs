//! A real one-node Slurm cluster for the tests: munged, slurmctld and slurmd from the Debian
//! packages (`slurmctld`, `slurmd`, `slurm-client`, `munge`), configured in a temporary folder
//! with ports of its own, started by the test and stopped when it is dropped. Job completions
//! go to a text file, which `sacct --completion` reads (no accounting database).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const PROGRAMS: [&str; 8] = [
    "munged",
    "slurmctld",
    "slurmd",
    "sbatch",
    "squeue",
    "sacct",
    "sinfo",
    "scancel",
];

/// The running cluster.
pub struct Cluster {
    pub dir: PathBuf,
    pub conf: PathBuf,
}

fn find(program: &str) -> Option<PathBuf> {
    let paths = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&paths)
        .chain(["/usr/sbin".into(), "/sbin".into()])
        .map(|d| d.join(program))
        .find(|p| p.is_file())
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

impl Cluster {
    /// Start a cluster, or say `SKIPPED: <reason>` and give `None` where it cannot run here.
    pub fn start(name: &str) -> Option<Cluster> {
        if let Some(missing) = PROGRAMS.iter().find(|p| find(p).is_none()) {
            println!(
                "SKIPPED: `{missing}` is not installed (apt-get install slurmctld slurmd \
                 slurm-client munge)"
            );
            return None;
        }
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            println!("SKIPPED: slurmd must run as root to start jobs");
            return None;
        }
        let dir = std::env::temp_dir().join(format!("skild-slurm-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for sub in ["munge", "state", "spool", "log"] {
            std::fs::create_dir_all(dir.join(sub)).unwrap();
        }
        let key = dir.join("munge/munge.key");
        let bytes: Vec<u8> = (0..1024u32)
            .map(|i| (i * 2654435761u32 >> 13) as u8)
            .collect();
        std::fs::write(&key, bytes).unwrap();
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        let socket = dir.join("munge/munge.socket");
        let munged = Command::new(find("munged").unwrap())
            .arg(format!("--key-file={}", key.display()))
            .arg(format!("--socket={}", socket.display()))
            .arg(format!(
                "--pid-file={}",
                dir.join("munge/munged.pid").display()
            ))
            .arg(format!(
                "--log-file={}",
                dir.join("munge/munged.log").display()
            ))
            .arg(format!(
                "--seed-file={}",
                dir.join("munge/munge.seed").display()
            ))
            .arg("--force")
            .status()
            .unwrap();
        assert!(munged.success(), "munged did not start");
        let host = String::from_utf8(Command::new("hostname").output().unwrap().stdout)
            .unwrap()
            .trim()
            .to_string();
        let p = |s: &str| dir.join(s).display().to_string();
        let conf = dir.join("slurm.conf");
        let text = format!(
            "ClusterName=skildtest\nSlurmctldHost={host}(127.0.0.1)\nSlurmUser=root\n\
             AuthType=auth/munge\nAuthInfo=socket={socket}\nCredType=cred/munge\n\
             SlurmctldPort={ctld}\nSlurmdPort={d}\nStateSaveLocation={state}\n\
             SlurmdSpoolDir={spool}\nSlurmctldPidFile={ctld_pid}\nSlurmdPidFile={d_pid}\n\
             SlurmctldLogFile={ctld_log}\nSlurmdLogFile={d_log}\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
             SchedulerType=sched/backfill\nSelectType=select/cons_tres\n\
             SelectTypeParameters=CR_Core\nReturnToService=2\n\
             AccountingStorageType=accounting_storage/none\nJobCompType=jobcomp/filetxt\n\
             JobCompLoc={comp}\nJobAcctGatherType=jobacct_gather/none\nMpiDefault=none\n\
             KillWait=5\nMinJobAge=600\n\
             NodeName={host} NodeAddr=127.0.0.1 CPUs=2 RealMemory=2000 State=UNKNOWN\n\
             PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            socket = socket.display(),
            ctld = free_port(),
            d = free_port(),
            state = p("state"),
            spool = p("spool"),
            ctld_pid = p("slurmctld.pid"),
            d_pid = p("slurmd.pid"),
            ctld_log = p("log/slurmctld.log"),
            d_log = p("log/slurmd.log"),
            comp = p("log/jobcomp.txt"),
        );
        std::fs::write(&conf, text).unwrap();
        let cluster = Cluster { dir, conf };
        for daemon in ["slurmctld", "slurmd"] {
            let ok = Command::new(find(daemon).unwrap())
                .arg("-f")
                .arg(&cluster.conf)
                .env("SLURM_CONF", &cluster.conf)
                .status()
                .unwrap()
                .success();
            assert!(ok, "{daemon} did not start: {}", cluster.logs());
        }
        let start = Instant::now();
        while !cluster.run("sinfo", &["-h", "-o", "%T"]).contains("idle") {
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "the node never became idle: {}",
                cluster.logs()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        Some(cluster)
    }

    /// A Slurm client command against this cluster; its stdout.
    pub fn run(&self, program: &str, args: &[&str]) -> String {
        let out = self.command(program).args(args).output().unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// `program` with this cluster's `SLURM_CONF`.
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut cmd = Command::new(program);
        cmd.env("SLURM_CONF", &self.conf);
        cmd
    }

    /// Wait until no job is queued or running (at most `limit`).
    pub fn wait_idle(&self, limit: Duration) {
        let start = Instant::now();
        while !self.run("squeue", &["-h", "-o", "%i"]).trim().is_empty() {
            assert!(
                start.elapsed() < limit,
                "jobs still queued after {limit:?}: {}",
                self.run("squeue", &[])
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    /// Slurm's state of job `id` as `sacct --completion` prints it (empty while it runs).
    pub fn sacct_state(&self, id: &str) -> String {
        self.run("sacct", &["-c", "-n", "-P", "-j", id, "-o", "JobID,State"])
            .lines()
            .filter_map(|l| l.split_once('|'))
            .filter(|(j, _)| *j == id)
            .map(|(_, s)| s.to_string())
            .last()
            .unwrap_or_default()
    }

    fn logs(&self) -> String {
        ["log/slurmctld.log", "log/slurmd.log", "munge/munged.log"]
            .iter()
            .map(|f| {
                format!(
                    "\n== {f}\n{}",
                    std::fs::read_to_string(self.dir.join(f)).unwrap_or_default()
                )
            })
            .collect()
    }

    fn kill_pid_file(&self, file: &Path) {
        if let Some(pid) = std::fs::read_to_string(file)
            .ok()
            .and_then(|t| t.trim().parse::<i32>().ok())
        {
            // SAFETY: kill(2) on a daemon this cluster started.
            unsafe { libc::kill(pid, libc::SIGTERM) };
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = self.command("scancel").args(["--user", "root"]).status();
        for f in ["slurmd.pid", "slurmctld.pid", "munge/munged.pid"] {
            self.kill_pid_file(&self.dir.join(f));
        }
        std::thread::sleep(Duration::from_millis(500));
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
