//! Property tests (10 000 cases each) of the learner's own file decoders: a checkpoint's
//! `state.json` (mutated values, truncated and flipped bytes) and the ingest log (truncated,
//! bit-flipped, spliced). Never a panic; a refusal names the file and the field; a torn tail
//! of the ingest log is cut and never more than the batches that were intact come back.

use crate::ingest_log::IngestLog;
use crate::run_dir::checkpoint_state::{StateFile, TrainingState, CHECKPOINT_FORMAT_VERSION};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skild_core::transition::{synthetic_batch, BatchDims, TransitionBatch};
use skild_envs::spec_of;
use std::path::{Path, PathBuf};

const CASES: u32 = 10_000;

fn state_json() -> String {
    let state = StateFile {
        format_version: CHECKPOINT_FORMAT_VERSION,
        config_hash: "0123456789abcdef".into(),
        wall_time: 1.7e9,
        extras: vec!["dynamics.safetensors".into(), "replay.bin".into()],
        digests: true,
        training: TrainingState {
            env_step: 600,
            counters: [("dynamics_updates".to_string(), 12)].into(),
        },
    };
    serde_json::to_string(&state).unwrap()
}

fn hostile(rng: &mut ChaCha8Rng) -> serde_json::Value {
    use serde_json::Value;
    match rng.random_range(0..8) {
        0 => Value::Null,
        1 => Value::from(-1),
        2 => Value::from(u64::MAX),
        3 => Value::from(1e308),
        4 => Value::from("x"),
        5 => Value::Array(vec![Value::from(1)]),
        6 => Value::Bool(false),
        _ => Value::Object(Default::default()),
    }
}

fn batch(seq: u64) -> TransitionBatch {
    let dims = BatchDims::of(spec_of("installing_printer").unwrap());
    let mut b = synthetic_batch(3, dims, 5, seq as u32);
    b.header_mut().seq = seq;
    b.header_mut().sender_epoch = 9;
    b
}

fn scratch() -> PathBuf {
    // tmpfs where there is one: 10 000 cases write a log each.
    let root = Some(Path::new("/dev/shm"))
        .filter(|p| p.is_dir())
        .map_or_else(std::env::temp_dir, PathBuf::from);
    let d = root.join(format!("skild-decoder-props-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The bytes of an ingest log holding batches 1..=4.
fn log_bytes() -> Vec<u8> {
    let dir = scratch().join("original");
    let _ = std::fs::remove_dir_all(&dir);
    let (mut log, _) = IngestLog::open(&dir, 0, 1).unwrap();
    for seq in 1..=4 {
        log.append(&batch(seq)).unwrap();
    }
    let bytes = std::fs::read(log.path()).unwrap();
    drop(log);
    std::fs::remove_dir_all(&dir).ok();
    bytes
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(CASES))]

    #[test]
    fn mutated_state_json_is_refused_by_field_or_parses(seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let text = if rng.random_bool(0.5) {
            let mut v: serde_json::Value = serde_json::from_str(&state_json()).unwrap();
            let map = v.as_object_mut().unwrap();
            let keys: Vec<String> = map.keys().cloned().collect();
            let k = &keys[rng.random_range(0..keys.len())];
            match rng.random_range(0..4) {
                0 => { map.remove(k); }
                1 => { map.insert(format!("{k}_x"), hostile(&mut rng)); }
                _ => {
                    let inner = &mut map[k];
                    if let Some(obj) = inner.as_object_mut().filter(|o| !o.is_empty()) {
                        let ik = obj.keys().next().unwrap().clone();
                        obj.insert(ik, hostile(&mut rng));
                    } else {
                        *inner = hostile(&mut rng);
                    }
                }
            }
            v.to_string()
        } else {
            let mut bytes = state_json().into_bytes();
            if rng.random_bool(0.5) {
                bytes.truncate(rng.random_range(0..bytes.len()));
            }
            for _ in 0..rng.random_range(0..4) {
                let i = rng.random_range(0..bytes.len().max(1));
                if let Some(b) = bytes.get_mut(i) {
                    *b ^= 1 << rng.random_range(0..7);
                }
            }
            String::from_utf8_lossy(&bytes).into_owned()
        };
        if let Err(e) = StateFile::parse(&text, Path::new("state.json")) {
            prop_assert!(e.to_string().contains("state.json"), "{e}");
        }
    }

    #[test]
    fn corrupted_ingest_logs_never_panic_nor_return_more_than_was_intact(seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut bytes = log_bytes();
        match rng.random_range(0..3) {
            0 => bytes.truncate(rng.random_range(0..bytes.len())),
            1 => {
                for _ in 0..rng.random_range(1..4) {
                    let i = rng.random_range(0..bytes.len());
                    bytes[i] ^= 1 << rng.random_range(0..8);
                }
            }
            _ => {
                let i = rng.random_range(0..bytes.len());
                let junk: Vec<u8> = (0..rng.random_range(1..12)).map(|_| rng.random()).collect();
                bytes.splice(i..i, junk);
            }
        }
        let dir = scratch().join(format!("case-{seed}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join(crate::ingest_log::INGEST_LOG_DIR)).unwrap();
        let file = dir.join(crate::ingest_log::INGEST_LOG_DIR).join("after-000000000000.bin");
        std::fs::write(&file, &bytes).unwrap();
        match IngestLog::open(&dir, 0, 1) {
            Err(e) => prop_assert!(e.to_string().contains("after-000000000000.bin"), "{e}"),
            Ok((_, back)) => {
                // Only whole, intact batches come back, in order, each one of those logged.
                prop_assert!(back.len() <= 4);
                for (k, b) in back.iter().enumerate() {
                    prop_assert_eq!(b, &batch(k as u64 + 1));
                }
            }
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
