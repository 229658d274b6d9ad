//! The vendored candle-core's matmul census (change 7 of vendor/candle-core/SKILD-PATCH.md). The
//! census is process-wide, so this file holds one test: its own binary, no other test's matmuls.

use candle_core::cpu_backend::matmul_census::{self, MatmulShape};
use candle_core::{Device, Tensor};

fn shape(batch: usize, m: usize, k: usize, n: usize, lhs_t: bool, rhs_t: bool) -> MatmulShape {
    MatmulShape {
        batch,
        m,
        k,
        n,
        lhs_transposed: lhs_t,
        rhs_transposed: rhs_t,
    }
}

#[test]
fn an_open_census_records_each_matmul_as_the_backend_ran_it() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let a = Tensor::randn(0f32, 1.0, (2, 3, 4), &dev)?;
    let b = Tensor::randn(0f32, 1.0, (2, 4, 5), &dev)?;
    let a_t = Tensor::randn(0f32, 1.0, (2, 4, 3), &dev)?.transpose(1, 2)?;
    let b_t = Tensor::randn(0f32, 1.0, (2, 5, 4), &dev)?.transpose(1, 2)?;
    let shared = Tensor::randn(0f32, 1.0, (4, 5), &dev)?;

    a.matmul(&b)?; // before the census: not recorded
    matmul_census::open();
    a.matmul(&b)?;
    a_t.matmul(&b)?;
    a.matmul(&b_t)?;
    // One rhs for every batch: the backend stacks the batches into the rows of one product.
    a.broadcast_matmul(&shared)?;
    let recorded = matmul_census::close();
    a.matmul(&b)?; // after it: not recorded

    assert_eq!(
        recorded,
        vec![
            shape(2, 3, 4, 5, false, false),
            shape(2, 3, 4, 5, true, false),
            shape(2, 3, 4, 5, false, true),
            shape(1, 6, 4, 5, false, false),
        ]
    );
    assert_eq!(recorded[0].flops(), 2.0 * 2.0 * 3.0 * 4.0 * 5.0);
    assert!(
        matmul_census::close().is_empty(),
        "a closed census records nothing"
    );
    Ok(())
}
