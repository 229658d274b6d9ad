//! Mutual TLS between the roles through the real binary, with certificates made at run time:
//! model server, learner and an actor with certificates of one CA train a short run, and
//! `skild stats` with a certificate reads it; an actor without TLS and one whose certificate
//! another CA signed are refused at the handshake, the learner logs each refusal, and none of
//! their transitions is stored; `skild stats` in plain text gets no answer.

mod common;

use common::{free_port, scratch, skild_cmd, without_ansi, KillOnDrop};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
    KeyUsagePurpose,
};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

struct Ca {
    cert: rcgen::Certificate,
    key: KeyPair,
}

impl Ca {
    fn new(name: &str) -> Ca {
        let key = KeyPair::generate().unwrap();
        let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
        p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        p.distinguished_name.push(DnType::CommonName, name);
        p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        Ca {
            cert: p.self_signed(&key).unwrap(),
            key,
        }
    }

    /// Write `<name>.pem` and `<name>.key` (valid for localhost and 127.0.0.1) into `dir`.
    fn issue(&self, dir: &Path, name: &str) -> (PathBuf, PathBuf) {
        let key = KeyPair::generate().unwrap();
        let mut p =
            CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()]).unwrap();
        p.distinguished_name.push(DnType::CommonName, name);
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let cert = p.signed_by(&key, &self.cert, &self.key).unwrap();
        let (c, k) = (
            dir.join(format!("{name}.pem")),
            dir.join(format!("{name}.key")),
        );
        std::fs::write(&c, cert.pem()).unwrap();
        std::fs::write(&k, key.serialize_pem()).unwrap();
        (c, k)
    }
}

fn start(dir: &Path, log: &str, args: &[String]) -> KillOnDrop {
    let out = std::fs::File::create(dir.join(log)).unwrap();
    KillOnDrop(
        skild_cmd()
            .args(args)
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .expect("start skild"),
    )
}

fn strings(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| s.to_string()).collect()
}

fn tls_flags(cert: &Path, key: &Path, ca: &Path) -> Vec<String> {
    vec![
        "--tls-cert".into(),
        cert.display().to_string(),
        "--tls-key".into(),
        key.display().to_string(),
        "--tls-ca".into(),
        ca.display().to_string(),
    ]
}

#[test]
fn roles_talk_over_mutual_tls_and_actors_without_a_valid_certificate_are_refused() {
    let dir = scratch("tls");
    std::fs::create_dir_all(&dir).unwrap();
    let ca = Ca::new("skild test CA");
    let ca_pem = dir.join("ca.pem");
    std::fs::write(&ca_pem, ca.cert.pem()).unwrap();
    let tls = |name: &str| {
        let (c, k) = ca.issue(&dir, name);
        tls_flags(&c, &k, &ca_pem)
    };
    let (model, ingest, stats) = (free_port(), free_port(), free_port());
    let run = dir.join("run");
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/configs/tiny.toml");
    let common = strings(&[
        "--config",
        config.to_str().unwrap(),
        "--env",
        "installing_printer",
        "--graphs",
        "ground-truth",
    ]);

    let mut args = strings(&["model-server", "--addr", &model]);
    args.extend(tls("model-server"));
    let _model_server = start(&dir, "model-server.log", &args);
    let mut args = strings(&[
        "learner",
        "--run-dir",
        run.to_str().unwrap(),
        "--ingest-addr",
        &ingest,
        "--stats-addr",
        &stats,
        "--model-server",
        &model,
        "--streams",
        "12",
        "--steps",
        "3000",
    ]);
    args.extend(common.clone());
    args.extend(tls("learner"));
    let mut learner = start(&dir, "learner.log", &args);
    let actor = |id: &str, tls: Vec<String>| {
        let mut args = strings(&[
            "actor",
            "--id",
            id,
            "--transport",
            "grpc",
            "--learner",
            &ingest,
            "--model-server",
            &model,
        ]);
        args.extend(common.clone());
        args.extend(tls);
        args
    };
    let _good = start(&dir, "actor-0.log", &actor("0", tls("actor-0")));
    // No TLS at all, and a certificate of another CA (trusting ours, so only the learner refuses).
    let _plain = start(&dir, "actor-1.log", &actor("1", vec![]));
    let other = Ca::new("another CA");
    let (c, k) = other.issue(&dir, "intruder");
    let _intruder = start(&dir, "actor-2.log", &actor("2", tls_flags(&c, &k, &ca_pem)));
    let log =
        |name: &str| without_ansi(&std::fs::read_to_string(dir.join(name)).unwrap_or_default());

    // `skild stats` with a certificate follows the run; without one it gets no answer.
    let operator = tls("operator");
    let stats_json = |tls: &[String]| {
        skild_cmd()
            .args(["stats", "--addr", &stats, "--json", "--timeout-ms", "2000"])
            .args(tls)
            .output()
            .unwrap()
    };
    let deadline = Instant::now() + Duration::from_secs(240);
    loop {
        assert!(
            Instant::now() < deadline,
            "no env steps over TLS:\n{}\n{}",
            log("learner.log"),
            log("actor-0.log")
        );
        let out = stats_json(&operator);
        let steps = serde_json::from_slice::<serde_json::Value>(&out.stdout)
            .ok()
            .and_then(|v| v["env_steps"].as_u64());
        if steps.is_some_and(|s| s > 0) {
            break;
        }
        if learner.0.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(300));
    }
    // `skild health` (the containers' health check) takes the same flags.
    let health = |tls: &[String]| {
        skild_cmd()
            .args(["health", "--addr", &stats, "--timeout-ms", "2000"])
            .args(tls)
            .output()
            .unwrap()
    };
    let plain_health = health(&[]);
    let tls_health = health(&operator);
    let plain = stats_json(&[]);
    if learner.0.try_wait().unwrap().is_none() {
        assert!(
            tls_health.status.success(),
            "`skild health` with a certificate: {}{}",
            String::from_utf8_lossy(&tls_health.stdout),
            String::from_utf8_lossy(&tls_health.stderr)
        );
        assert!(String::from_utf8_lossy(&tls_health.stdout).contains("SERVING"));
        assert_eq!(
            plain_health.status.code(),
            Some(1),
            "plain `skild health` against the TLS learner must fail"
        );
        assert_eq!(
            plain.status.code(),
            Some(1),
            "plain `skild stats` against the TLS learner must fail: {}",
            String::from_utf8_lossy(&plain.stdout)
        );
    }

    let status = loop {
        if let Some(s) = learner.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "the learner did not finish:\n{}",
            log("learner.log")
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let learner_log = log("learner.log");
    assert!(status.success(), "{learner_log}\n{}", log("actor-0.log"));
    let refusals = learner_log.matches("refused a TLS connection").count();
    assert!(
        refusals >= 2,
        "the learner logs each refused actor ({refusals} refusals):\n{learner_log}"
    );
    assert!(
        log("model-server.log").contains("refused a TLS connection"),
        "the model server refuses the plain actor too:\n{}",
        log("model-server.log")
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("learner_summary.json")).unwrap())
            .unwrap();
    let per_actor = summary["transitions_per_actor"].as_object().unwrap();
    assert_eq!(
        per_actor.keys().collect::<Vec<_>>(),
        ["0"],
        "only the actor with a valid certificate was stored: {summary}"
    );
    assert!(per_actor["0"].as_u64().unwrap() >= 3000, "{summary}");
    std::fs::remove_dir_all(&dir).ok();
}
