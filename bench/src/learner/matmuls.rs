//! The matmuls of a timed call: a census of the gemm calls the CPU backend ran (vendored
//! candle-core's `matmul_census`), each shape then timed alone, and the machine's matmul rate at
//! a given shape.

use std::collections::HashMap;

use candle_core::cpu_backend::matmul_census::{self, MatmulShape};
use candle_core::{Device, Tensor};

use super::timing::{time_calls, Timed};
use super::LearnerBenchError;

/// The matmuls of one call as the CPU backend ran them (a census of one call), and what they
/// cost when each runs alone at its shape: the call's time if nothing but its matmuls cost
/// anything, at the speed gemm reaches on those shapes on this machine.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MatmulCensus {
    /// gemm calls of one call (a batched product counts once).
    pub gemm_calls: usize,
    /// Distinct shapes among them.
    pub shapes: usize,
    /// Their FLOPs (2 per multiply-add), counted from the shapes the backend ran.
    pub flops: f64,
    /// Seconds of one call's matmuls, each shape timed alone.
    pub seconds_alone: f64,
}

impl MatmulCensus {
    /// GFLOP/s of the call's matmuls when each runs alone (0 for a call that ran none).
    pub fn gflops_alone(&self) -> f64 {
        if self.seconds_alone > 0.0 {
            self.flops / self.seconds_alone / 1e9
        } else {
            0.0
        }
    }
}

/// Matmul throughput of one shape.
#[derive(Debug, Clone, PartialEq)]
pub struct MatmulRate {
    /// `(batch, m, k, n)`: `batch` independent (m×k)·(k×n) products.
    pub shape: (usize, usize, usize, usize),
    /// GFLOP/s.
    pub gflops: f64,
}

/// The matmuls `call` runs once: a census of one call.
fn census_of(
    call: &mut impl FnMut() -> Result<(), LearnerBenchError>,
) -> Result<Vec<MatmulShape>, LearnerBenchError> {
    matmul_census::open();
    let done = call();
    let shapes = matmul_census::close();
    done.map(|()| shapes)
}

/// Times each matmul shape alone, once per run, for every item's census.
pub(crate) struct ShapeTimer {
    seconds_per_shape: f64,
    seconds_per_product: HashMap<MatmulShape, f64>,
}

impl ShapeTimer {
    /// A timer that times each new shape for `seconds_per_shape` (best of three).
    pub(crate) fn new(seconds_per_shape: f64) -> Self {
        ShapeTimer {
            seconds_per_shape,
            seconds_per_product: HashMap::new(),
        }
    }

    /// Time `call` for `seconds` ([`time_calls`]), then take the census of one more call.
    pub(crate) fn time_and_census(
        &mut self,
        seconds: f64,
        mut call: impl FnMut() -> Result<(), LearnerBenchError>,
    ) -> Result<(Timed, MatmulCensus), LearnerBenchError> {
        let timed = time_calls(seconds, &mut call)?;
        let census = self.census(&census_of(&mut call)?)?;
        Ok((timed, census))
    }

    /// The census of `shapes` (one call's matmuls), timing the shapes not yet timed.
    fn census(&mut self, shapes: &[MatmulShape]) -> Result<MatmulCensus, LearnerBenchError> {
        let mut counts: HashMap<MatmulShape, usize> = HashMap::new();
        for s in shapes {
            *counts.entry(*s).or_default() += 1;
        }
        let mut seconds_alone = 0.0;
        for (shape, count) in &counts {
            let each = match self.seconds_per_product.get(shape) {
                Some(s) => *s,
                None => {
                    let s = time_shape(shape, self.seconds_per_shape)?;
                    self.seconds_per_product.insert(*shape, s);
                    s
                }
            };
            seconds_alone += each * *count as f64;
        }
        Ok(MatmulCensus {
            gemm_calls: shapes.len(),
            shapes: counts.len(),
            flops: shapes.iter().map(MatmulShape::flops).sum(),
            seconds_alone,
        })
    }
}

/// Random f32 operands of `shape`, laid out as the census saw them (a transposed operand is a
/// transposed view of a contiguous tensor).
fn shape_operands(shape: &MatmulShape) -> Result<(Tensor, Tensor), LearnerBenchError> {
    let dev = Device::Cpu;
    let b = shape.batch;
    let operand = |rows: usize, cols: usize, transposed: bool| -> candle_core::Result<Tensor> {
        Ok(if transposed {
            Tensor::randn(0f32, 1.0, (b, cols, rows), &dev)?.transpose(1, 2)?
        } else {
            Tensor::randn(0f32, 1.0, (b, rows, cols), &dev)?
        })
    };
    Ok((
        operand(shape.m, shape.k, shape.lhs_transposed)?,
        operand(shape.k, shape.n, shape.rhs_transposed)?,
    ))
}

/// Mean seconds of `lhs · rhs` over at least `seconds` ([`time_calls`]).
fn seconds_per_matmul(lhs: &Tensor, rhs: &Tensor, seconds: f64) -> Result<f64, LearnerBenchError> {
    Ok(time_calls(seconds, || {
        lhs.matmul(rhs)?;
        Ok(())
    })?
    .seconds_per_call)
}

/// Seconds of one matmul of `shape`, its operands laid out as the census saw them: the best of
/// three timings of `seconds` each, since this is a ceiling and a noisy machine only slows it.
fn time_shape(shape: &MatmulShape, seconds: f64) -> Result<f64, LearnerBenchError> {
    let (lhs, rhs) = shape_operands(shape)?;
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        best = best.min(seconds_per_matmul(&lhs, &rhs, seconds)?);
    }
    Ok(best)
}

/// GFLOP/s of `batch` (m×k)·(k×n) f32 products on the CPU.
pub fn matmul_rate(
    batch: usize,
    m: usize,
    k: usize,
    n: usize,
    seconds: f64,
) -> Result<MatmulRate, LearnerBenchError> {
    let shape = MatmulShape {
        batch,
        m,
        k,
        n,
        lhs_transposed: false,
        rhs_transposed: false,
    };
    let (lhs, rhs) = shape_operands(&shape)?;
    let s = seconds_per_matmul(&lhs, &rhs, seconds)?;
    Ok(MatmulRate {
        shape: (batch, m, k, n),
        gflops: shape.flops() / s / 1e9,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::MATMUL_TESTS;

    #[test]
    fn a_census_counts_each_shape_once_and_times_it_once() {
        let _alone = MATMUL_TESTS.lock().unwrap_or_else(|e| e.into_inner());
        let (lhs, rhs) = (
            Tensor::ones((4, 8), candle_core::DType::F32, &Device::Cpu).unwrap(),
            Tensor::ones((8, 3), candle_core::DType::F32, &Device::Cpu).unwrap(),
        );
        let mut timer = ShapeTimer::new(0.001);
        let (timed, census) = timer
            .time_and_census(0.0, || {
                lhs.matmul(&rhs)?;
                lhs.matmul(&rhs)?;
                Ok(())
            })
            .unwrap();
        assert_eq!(timed.calls, 2);
        assert_eq!((census.gemm_calls, census.shapes), (2, 1), "{census:?}");
        assert_eq!(census.flops, 2.0 * 2.0 * 4.0 * 8.0 * 3.0);
        assert!(census.seconds_alone > 0.0 && census.gflops_alone() > 0.0);
        assert_eq!(timer.seconds_per_product.len(), 1);
    }

    #[test]
    fn a_call_without_matmuls_has_an_empty_census() {
        let _alone = MATMUL_TESTS.lock().unwrap_or_else(|e| e.into_inner());
        let mut timer = ShapeTimer::new(0.001);
        let (_, census) = timer.time_and_census(0.0, || Ok(())).unwrap();
        assert_eq!(census, MatmulCensus::default());
        assert_eq!(census.gflops_alone(), 0.0);
    }

    #[test]
    fn the_matmul_rate_is_positive_and_names_its_shape() {
        let _alone = MATMUL_TESTS.lock().unwrap_or_else(|e| e.into_inner());
        let r = matmul_rate(2, 16, 8, 4, 0.001).unwrap();
        assert_eq!(r.shape, (2, 16, 8, 4));
        assert!(r.gflops > 0.0, "{r:?}");
    }
}
