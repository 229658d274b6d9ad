//! The changes of `vendor/candle-core` (see its SKILD-PATCH.md) must not change a result:
//! sums over non-trailing dims, gradients stored without a zero-filled start, matmul outputs
//! written without zero-filling first, and batches of small products one per rayon task.

use candle_core::{Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A fixed stream of values in [-1000, 1000), so every case is the same on every machine.
struct Values(ChaCha8Rng);

impl Values {
    fn new(seed: u64) -> Self {
        Values(ChaCha8Rng::seed_from_u64(seed))
    }

    fn next(&mut self) -> f32 {
        self.0.random_range(-1000.0..1000.0)
    }
}

/// Sums `values` (row-major, shape `dims`) over `reduce`, adding the source elements into their
/// destination in memory order: the order the unpatched candle used.
fn memory_order_sum(values: &[f32], dims: &[usize], reduce: &[usize]) -> Vec<f32> {
    let kept: Vec<usize> = dims
        .iter()
        .enumerate()
        .map(|(k, &d)| if reduce.contains(&k) { 1 } else { d })
        .collect();
    let mut dst = vec![0f32; kept.iter().product()];
    for (i, &v) in values.iter().enumerate() {
        let (mut rest, mut offset, mut scale) = (i, 0, 1);
        for k in (0..dims.len()).rev() {
            let index = rest % dims[k];
            rest /= dims[k];
            if !reduce.contains(&k) {
                offset += index * scale;
            }
            scale *= kept[k];
        }
        dst[offset] += v;
    }
    dst
}

#[test]
fn sum_keepdim_over_any_dims_equals_the_memory_order_sum() -> candle_core::Result<()> {
    let mut values = Values::new(12345);
    let mut checked = 0;
    for rank in 1..=4usize {
        for code in 0..5usize.pow(rank as u32) {
            let dims: Vec<usize> = (0..rank).map(|k| code / 5usize.pow(k as u32) % 5).collect();
            let data: Vec<f32> = (0..dims.iter().product::<usize>())
                .map(|_| values.next())
                .collect();
            let t = Tensor::from_vec(data.clone(), dims.as_slice(), &Device::Cpu)?;
            for mask in 1..(1usize << rank) {
                let reduce: Vec<usize> = (0..rank).filter(|k| mask >> k & 1 == 1).collect();
                let got = t
                    .sum_keepdim(reduce.as_slice())?
                    .flatten_all()?
                    .to_vec1::<f32>()?;
                let want = memory_order_sum(&data, &dims, &reduce);
                assert_eq!(got.len(), want.len(), "dims {dims:?} reduce {reduce:?}");
                // Sums over trailing dims take candle's SIMD path, which adds in another order.
                let trailing = reduce
                    .iter()
                    .rev()
                    .enumerate()
                    .all(|(i, &d)| d == rank - 1 - i);
                for (g, w) in got.iter().zip(&want) {
                    if trailing {
                        assert!(
                            (g - w).abs() <= 1e-3 * (1.0 + w.abs()),
                            "dims {dims:?} reduce {reduce:?}"
                        );
                    } else {
                        assert_eq!(
                            g.to_bits(),
                            w.to_bits(),
                            "dims {dims:?} reduce {reduce:?}: {g} != {w}"
                        );
                    }
                }
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 5 + 25 * 3 + 125 * 7 + 625 * 15);
    Ok(())
}

#[test]
fn broadcast_bias_gradient_sums_over_the_batch() -> candle_core::Result<()> {
    // y = x·W + b over a [3, 2, 4] batch; dL/db of L = Σ y·c is Σ over the two batch dims of c.
    let mut values = Values::new(7);
    let x = Tensor::from_vec(
        (0..24).map(|_| values.next()).collect::<Vec<_>>(),
        (3, 2, 4),
        &Device::Cpu,
    )?;
    let w = Var::from_tensor(&Tensor::from_vec(
        (0..20).map(|_| values.next() / 1000.0).collect::<Vec<_>>(),
        (4, 5),
        &Device::Cpu,
    )?)?;
    let b = Var::from_tensor(&Tensor::zeros(5, candle_core::DType::F32, &Device::Cpu)?)?;
    let c_data: Vec<f32> = (0..30).map(|_| values.next()).collect();
    let c = Tensor::from_vec(c_data.clone(), (3, 2, 5), &Device::Cpu)?;
    let y = x
        .broadcast_matmul(w.as_tensor())?
        .broadcast_add(b.as_tensor())?;
    let grads = (y * &c)?.sum_all()?.backward()?;
    let got = grads
        .get(b.as_tensor())
        .expect("b has a gradient")
        .to_vec1::<f32>()?;
    let want = memory_order_sum(&c_data, &[6, 5], &[0]);
    assert_eq!(got, want);
    Ok(())
}

#[test]
fn gradients_of_a_variable_used_several_times_add_up() -> candle_core::Result<()> {
    // f = Σ (a − b + a·b): df/da = 1 + b, df/db = −1 + a. b's first contribution is the negated
    // one (the patched `accumulate_neg`), a's first is stored as it is.
    let a = Var::new(&[1.5f32, -2.0, 0.25], &Device::Cpu)?;
    let b = Var::new(&[4.0f32, 0.5, -3.0], &Device::Cpu)?;
    let f = ((a.as_tensor() - b.as_tensor())? + (a.as_tensor() * b.as_tensor())?)?.sum_all()?;
    let grads = f.backward()?;
    assert_eq!(
        grads.get(a.as_tensor()).unwrap().to_vec1::<f32>()?,
        vec![5.0, 1.5, -2.0]
    );
    assert_eq!(
        grads.get(b.as_tensor()).unwrap().to_vec1::<f32>()?,
        vec![0.5, -3.0, -0.75]
    );
    Ok(())
}

#[test]
fn matmul_equals_the_triple_loop_including_empty_inner_dims() -> candle_core::Result<()> {
    let mut values = Values::new(99);
    for (batch, m, k, n) in [(1, 1, 1, 1), (2, 3, 0, 4), (3, 17, 33, 9), (1, 64, 128, 64)] {
        let a: Vec<f32> = (0..batch * m * k).map(|_| values.next() / 100.0).collect();
        let b: Vec<f32> = (0..batch * k * n).map(|_| values.next() / 100.0).collect();
        let ta = Tensor::from_vec(a.clone(), (batch, m, k), &Device::Cpu)?;
        let tb = Tensor::from_vec(b.clone(), (batch, k, n), &Device::Cpu)?;
        let got = ta.matmul(&tb)?.flatten_all()?.to_vec1::<f32>()?;
        for p in 0..batch {
            for i in 0..m {
                for j in 0..n {
                    let want: f64 = (0..k)
                        .map(|l| a[(p * m + i) * k + l] as f64 * b[(p * k + l) * n + j] as f64)
                        .sum();
                    let g = got[(p * m + i) * n + j] as f64;
                    assert!(
                        (g - want).abs() <= 1e-3 * (1.0 + want.abs()),
                        "({batch},{m},{k},{n}) at {p},{i},{j}: {g} vs {want}"
                    );
                }
            }
        }
    }
    Ok(())
}

/// Change 6: a batch of small products runs one product per rayon task. Each product must give
/// the bits it gives alone, as a batch of one with the same strides (the path every product
/// took before: gemm shares it out itself), for plain and transposed operands (the backward
/// pass multiplies by transposed views), in rayon pools of 1, 2 and 3 threads, and on both
/// sides of the size limit.
#[test]
fn batched_matmul_gives_each_product_its_bits_computed_alone() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let mut values = Values::new(6);
    for &(b, m, k, n) in &[
        (6, 64, 128, 128),
        (6, 64, 128, 510),
        (3, 17, 33, 65),
        (4, 1, 7, 3),
        (2, 64, 512, 512),
    ] {
        let a: Vec<f32> = (0..b * m * k).map(|_| values.next()).collect();
        let c: Vec<f32> = (0..b * k * n).map(|_| values.next()).collect();
        let lhs = Tensor::from_vec(a, (b, m, k), &dev)?;
        let rhs = Tensor::from_vec(c, (b, k, n), &dev)?;
        // The same operands as transposed views: (b, k, m)ᵀ and (b, n, k)ᵀ.
        let lhs_t = lhs.transpose(1, 2)?.contiguous()?.transpose(1, 2)?;
        let rhs_t = rhs.transpose(1, 2)?.contiguous()?.transpose(1, 2)?;
        for (pair, (l, r)) in [(&lhs, &rhs), (&lhs_t, &rhs_t), (&lhs, &rhs_t)]
            .into_iter()
            .enumerate()
        {
            let alone: Vec<Vec<f32>> = (0..b)
                // A batch of one (narrow keeps the strides; `get` would copy a strided view).
                .map(|i| {
                    l.narrow(0, i, 1)?
                        .matmul(&r.narrow(0, i, 1)?)?
                        .flatten_all()?
                        .to_vec1::<f32>()
                })
                .collect::<candle_core::Result<_>>()?;
            for threads in [1, 2, 3] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .expect("a rayon pool");
                let batched = pool.install(|| l.matmul(r))?;
                for (i, want) in alone.iter().enumerate() {
                    let got = batched.get(i)?.flatten_all()?.to_vec1::<f32>()?;
                    let same = got
                        .iter()
                        .zip(want)
                        .all(|(x, y)| x.to_bits() == y.to_bits());
                    assert!(
                        same,
                        "product {i} of {b}×({m}×{k})·({k}×{n}), operands {pair}, {threads} threads"
                    );
                }
            }
        }
    }
    Ok(())
}
