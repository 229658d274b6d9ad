//! Helpers of the algo fixture tests: locate `shared/fixtures`, load a fixture JSON and compare
//! numbers with the fixture's stated tolerances.
#![allow(dead_code)]

use serde_json::Value;
use std::path::PathBuf;

/// Directory holding the reference fixtures: `$SKILD_SHARED/fixtures`, or the first
/// `shared/fixtures` found walking up from this crate's manifest directory.
pub fn fixtures_dir() -> PathBuf {
    if let Ok(shared) = std::env::var("SKILD_SHARED") {
        let dir = PathBuf::from(shared).join("fixtures");
        assert!(
            dir.is_dir(),
            "SKILD_SHARED is set but {} is not a directory",
            dir.display()
        );
        return dir;
    }
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let candidate = dir.join("shared").join("fixtures");
        if candidate.is_dir() {
            return candidate;
        }
        if !dir.pop() {
            panic!(
                "no shared/fixtures directory above {}; set SKILD_SHARED to the folder holding fixtures/",
                env!("CARGO_MANIFEST_DIR")
            );
        }
    }
}

/// Load one fixture file by name (e.g. `nstep_return.json`) and check its schema tag.
pub fn load(name: &str) -> Value {
    let path = fixtures_dir().join(name);
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let v: Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("parse {}: {e}", path.display()));
    assert_eq!(v["schema"], "skild-fixture/1", "{name}: unexpected schema");
    v
}

/// A numeric tolerance: pass if |a − b| ≤ abs or |a − b| ≤ rel·|b|.
#[derive(Debug, Clone, Copy)]
pub struct Tol {
    pub abs: f64,
    pub rel: f64,
}

impl Tol {
    /// Read `{"abs": …, "rel": …}` (either key optional) from a fixture's tolerances.
    pub fn from_json(v: &Value) -> Tol {
        assert!(v.is_object(), "tolerance entry {v} is not an object");
        Tol {
            abs: v["abs"].as_f64().unwrap_or(0.0),
            rel: v["rel"].as_f64().unwrap_or(0.0),
        }
    }

    pub fn ok(&self, got: f64, want: f64) -> bool {
        let d = (got - want).abs();
        d <= self.abs || d <= self.rel * want.abs()
    }
}

pub fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

pub fn f32s(v: &Value) -> Vec<f32> {
    f64s(v).into_iter().map(|x| x as f32).collect()
}

pub fn usizes(v: &Value) -> Vec<usize> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_u64().expect("non-negative integer") as usize)
        .collect()
}

pub fn i64s(v: &Value) -> Vec<i64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_i64().expect("integer"))
        .collect()
}

pub fn bools(v: &Value) -> Vec<bool> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_bool().expect("bool"))
        .collect()
}

pub fn rows<T>(v: &Value, f: impl Fn(&Value) -> T) -> Vec<T> {
    v.as_array().expect("array of rows").iter().map(f).collect()
}

/// Assert every element of `got` matches `want` within `tol`, naming the field and index.
pub fn assert_close(field: &str, got: &[f64], want: &[f64], tol: Tol) {
    assert_eq!(
        got.len(),
        want.len(),
        "{field}: length {} vs fixture {}",
        got.len(),
        want.len()
    );
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            tol.ok(*g, *w),
            "{field}[{i}]: got {g}, fixture {w} (tol {tol:?})"
        );
    }
}

/// Assert a 2-D table matches within `tol`.
pub fn assert_close_2d(field: &str, got: &[Vec<f64>], want: &[Vec<f64>], tol: Tol) {
    assert_eq!(
        got.len(),
        want.len(),
        "{field}: {} rows vs fixture {}",
        got.len(),
        want.len()
    );
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert_close(&format!("{field}[{i}]"), g, w, tol);
    }
}
