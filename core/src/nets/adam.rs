//! Adam (β = 0.9, 0.999, ε = 1e-8, no weight decay; torch's defaults) over a fixed, name-sorted
//! list of variables, shared by every learner (dynamics, skill networks, discriminator, PPO).
//!
//! The step runs as one fused in-place kernel per variable (param, m and v are each read and
//! written once) instead of a chain of tensor ops that each allocate a full-size temporary: on
//! the ~11 M parameters of the wide skill network the chain costs more than the matmuls.
//! The element maths is the same f32 sequence as the tensor-op form it replaced:
//! g ← g·s, m ← β1·m + (1−β1)·g, v ← β2·v + (1−β2)·g², p ← p − lr·(m/b1)/(√(v/b2) + ε).
//! The variables update side by side on the rayon threads, and large ones in blocks shared out
//! between them (the step is memory-bound; the bits do not depend on the thread count).
//!
//! *Stacked* variables (leading dim = F independent networks, e.g. the N factor nets) can keep
//! one step count per network and update only some networks in a step
//! ([`Adam::step_groups`]), which is exactly F separate torch optimisers.

use std::cell::RefCell;
use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, DType, Device, InplaceOp2, Layout, Tensor, Var};

/// Errors restoring an optimiser state; each names the offending tensor.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AdamStateError {
    #[error("Adam state tensor `{name}` is missing (expected shape {expected:?})")]
    Missing { name: String, expected: Vec<usize> },
    #[error("Adam state tensor `{name}` has shape {found:?} / {dtype}, expected {expected:?} / {want_dtype}")]
    Shape {
        name: String,
        found: Vec<usize>,
        dtype: String,
        expected: Vec<usize>,
        want_dtype: String,
    },
    #[error("Adam state tensor `{name}`: {why}")]
    Value { name: String, why: String },
}

/// Adam over named variables (see the module doc).
pub struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    /// Step count per group (1 group = plain Adam; F groups = stacked networks).
    steps: Vec<u64>,
    lr: f64,
}

impl std::fmt::Debug for Adam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Adam")
            .field("vars", &self.vars.len())
            .field("steps", &self.steps)
            .field("lr", &self.lr)
            .finish()
    }
}

impl Adam {
    /// β1.
    pub const BETA1: f64 = 0.9;
    /// β2.
    pub const BETA2: f64 = 0.999;
    /// ε added to √v̂.
    pub const EPS: f64 = 1e-8;

    /// Plain Adam (one step count) over `vars` (f32 variables, in the given order).
    pub fn new(vars: Vec<(String, Var)>, lr: f64) -> candle_core::Result<Self> {
        Self::stacked(vars, lr, 1)
    }

    /// Adam over `groups` stacked networks: every variable's leading dim must be `groups`
    /// (with `groups == 1` any shape is accepted).
    pub fn stacked(vars: Vec<(String, Var)>, lr: f64, groups: usize) -> candle_core::Result<Self> {
        if groups == 0 {
            candle_core::bail!("Adam needs at least one group");
        }
        for (name, var) in &vars {
            if var.dtype() != DType::F32 {
                candle_core::bail!("Adam variable `{name}` is {:?}, expected f32", var.dtype());
            }
            if groups > 1 && var.dims().first() != Some(&groups) {
                candle_core::bail!(
                    "stacked Adam variable `{name}` has shape {:?}; leading dim must be {groups}",
                    var.dims()
                );
            }
        }
        let m = vars
            .iter()
            .map(|(_, v)| vec![0f32; v.elem_count()])
            .collect();
        let v = vars
            .iter()
            .map(|(_, v)| vec![0f32; v.elem_count()])
            .collect();
        Ok(Adam {
            vars,
            m,
            v,
            steps: vec![0; groups],
            lr,
        })
    }

    /// The optimised variables in step order.
    pub fn vars(&self) -> &[(String, Var)] {
        &self.vars
    }

    /// Learning rate.
    pub fn lr(&self) -> f64 {
        self.lr
    }

    /// Steps taken per group.
    pub fn steps(&self) -> &[u64] {
        &self.steps
    }

    /// Apply `scale · grad` (the clip factor) to every variable that has a gradient.
    pub fn step(&mut self, grads: &GradStore, scale: f64) -> candle_core::Result<()> {
        let all = vec![true; self.steps.len()];
        self.step_groups(grads, scale, &all)
    }

    /// Like [`Adam::step`] but only for the groups with `active[g]`; the others keep their
    /// parameters, moments and step count (as if their optimiser was not called).
    pub fn step_groups(
        &mut self,
        grads: &GradStore,
        scale: f64,
        active: &[bool],
    ) -> candle_core::Result<()> {
        if active.len() != self.steps.len() {
            candle_core::bail!(
                "Adam step over {} groups given {} activity flags",
                self.steps.len(),
                active.len()
            );
        }
        for (s, a) in self.steps.iter_mut().zip(active) {
            *s += u64::from(*a);
        }
        let coefs: Vec<Option<(f32, f32)>> = self
            .steps
            .iter()
            .zip(active)
            .map(|(&s, &a)| {
                a.then(|| {
                    let bias1 = 1.0 - Self::BETA1.powi(s as i32);
                    let bias2 = 1.0 - Self::BETA2.powi(s as i32);
                    ((1.0 / bias1) as f32, (1.0 / bias2) as f32)
                })
            })
            .collect();
        // Variables are independent, so they update on all rayon threads at once: a net of
        // many small variables (none large enough to be cut in blocks) still uses every core.
        use rayon::prelude::*;
        let (coefs, lr) = (&coefs, self.lr as f32);
        self.vars
            .par_iter()
            .zip(self.m.par_iter_mut())
            .zip(self.v.par_iter_mut())
            .try_for_each(|(((_, var), m), v)| {
                let Some(g) = grads.get(var.as_tensor()) else {
                    return Ok(());
                };
                let g = g.contiguous()?;
                let kernel = AdamKernel {
                    m: RefCell::new(m),
                    v: RefCell::new(v),
                    coefs,
                    scale: scale as f32,
                    lr,
                };
                var.as_tensor().inplace_op2(&g, &kernel)
            })
    }

    /// The state for a checkpoint: `m.<var>`, `v.<var>` (f32, the variable's shape) and
    /// `steps` (i64, (groups,)).
    pub fn state(&self) -> candle_core::Result<Vec<(String, Tensor)>> {
        let mut out = Vec::with_capacity(2 * self.vars.len() + 1);
        for (k, (name, var)) in self.vars.iter().enumerate() {
            let shape = var.shape().clone();
            out.push((
                format!("m.{name}"),
                Tensor::from_slice(&self.m[k], shape.clone(), &Device::Cpu)?,
            ));
            out.push((
                format!("v.{name}"),
                Tensor::from_slice(&self.v[k], shape, &Device::Cpu)?,
            ));
        }
        let steps: Vec<i64> = self.steps.iter().map(|&s| s as i64).collect();
        out.push((
            "steps".into(),
            Tensor::from_vec(steps, self.steps.len(), &Device::Cpu)?,
        ));
        Ok(out)
    }

    /// Restore a state written by [`Adam::state`] (same names). Everything is checked before
    /// anything is written, so a failed load leaves the optimiser untouched.
    pub fn load_state(&mut self, state: &HashMap<String, Tensor>) -> Result<(), AdamStateError> {
        let get = |name: String, dims: &[usize], dtype: DType| -> Result<Tensor, AdamStateError> {
            let t = state.get(&name).ok_or_else(|| AdamStateError::Missing {
                name: name.clone(),
                expected: dims.to_vec(),
            })?;
            if t.dims() != dims || t.dtype() != dtype {
                return Err(AdamStateError::Shape {
                    name,
                    found: t.dims().to_vec(),
                    dtype: format!("{:?}", t.dtype()),
                    expected: dims.to_vec(),
                    want_dtype: format!("{dtype:?}"),
                });
            }
            Ok(t.clone())
        };
        let value_err = |name: &str, e: candle_core::Error| AdamStateError::Value {
            name: name.to_string(),
            why: e.to_string(),
        };
        let flat = |name: &str, t: Tensor| -> Result<Vec<f32>, AdamStateError> {
            t.flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(|e| value_err(name, e))
        };
        let mut m = Vec::with_capacity(self.vars.len());
        let mut v = Vec::with_capacity(self.vars.len());
        for (name, var) in &self.vars {
            let (mn, vn) = (format!("m.{name}"), format!("v.{name}"));
            m.push(flat(&mn, get(mn.clone(), var.dims(), DType::F32)?)?);
            v.push(flat(&vn, get(vn.clone(), var.dims(), DType::F32)?)?);
        }
        let steps_t = get("steps".into(), &[self.steps.len()], DType::I64)?;
        let steps: Vec<i64> = steps_t.to_vec1().map_err(|e| value_err("steps", e))?;
        if let Some(bad) = steps.iter().find(|s| **s < 0) {
            return Err(AdamStateError::Value {
                name: "steps".into(),
                why: format!("negative step count {bad}"),
            });
        }
        self.m = m;
        self.v = v;
        self.steps = steps.into_iter().map(|s| s as u64).collect();
        Ok(())
    }
}

/// Variables (per group) of at least this many elements update in parallel blocks.
const PARALLEL_MIN: usize = 1 << 16;
/// Elements per parallel block.
const PARALLEL_BLOCK: usize = 1 << 14;

/// The fused update of one variable (param in place, gradient read-only, moments in `m`/`v`).
struct AdamKernel<'a> {
    m: RefCell<&'a mut Vec<f32>>,
    v: RefCell<&'a mut Vec<f32>>,
    /// Per group: (1/bias1, 1/bias2), or None = leave the group alone.
    coefs: &'a [Option<(f32, f32)>],
    scale: f32,
    lr: f32,
}

/// One group's Adam step over slices of (param, grad, m, v).
#[derive(Debug, Clone, Copy)]
struct ElementStep {
    scale: f32,
    lr: f32,
    /// 1/bias1 and 1/bias2 of the group's step count.
    inv_b1: f32,
    inv_b2: f32,
}

impl ElementStep {
    /// Update every element. On x86-64 CPUs with AVX-512 (or AVX2) the same loop runs compiled
    /// for it: the same IEEE operations in the same order on 16 (or 8) lanes instead of SSE's 4
    /// (Rust never fuses a multiply and an add on its own), so the bits do not depend on the CPU.
    fn run(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked on the line above.
            return unsafe { self.run_avx512(p, g, m, v) };
        } else if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked on the line above.
            return unsafe { self.run_avx2(p, g, m, v) };
        }
        self.run_portable(p, g, m, v)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn run_avx512(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        self.run_portable(p, g, m, v)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn run_avx2(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        self.run_portable(p, g, m, v)
    }

    /// The element maths is the same f32 sequence as the tensor-op form (affine = x·mul + add).
    #[inline(always)]
    fn run_portable(&self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        let (b1, b2) = (Adam::BETA1 as f32, Adam::BETA2 as f32);
        let (c1, c2) = ((1.0 - Adam::BETA1) as f32, (1.0 - Adam::BETA2) as f32);
        let eps = Adam::EPS as f32;
        let ElementStep {
            scale,
            lr,
            inv_b1,
            inv_b2,
        } = *self;
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let g = g * scale + 0.0;
            *m = (*m * b1 + 0.0) + (g * c1 + 0.0);
            *v = (*v * b2 + 0.0) + ((g * g) * c2 + 0.0);
            let m_hat = *m * inv_b1 + 0.0;
            let v_hat = *v * inv_b2 + 0.0;
            let adjusted = m_hat / (v_hat.sqrt() * 1.0 + eps);
            *p -= adjusted * lr + 0.0;
        }
    }
}

impl InplaceOp2 for AdamKernel<'_> {
    fn name(&self) -> &'static str {
        "adam-step"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        let (CpuStorage::F32(p), CpuStorage::F32(g)) = (s1, s2) else {
            candle_core::bail!("adam-step expects f32 parameter and gradient");
        };
        let (Some((p0, p1)), Some((g0, g1))) = (l1.contiguous_offsets(), l2.contiguous_offsets())
        else {
            candle_core::bail!("adam-step expects contiguous parameter and gradient");
        };
        let (p, g) = (&mut p[p0..p1], &g[g0..g1]);
        let mut m = self.m.borrow_mut();
        let mut v = self.v.borrow_mut();
        if p.len() != g.len() || p.len() != m.len() {
            candle_core::bail!(
                "adam-step sizes differ: param {}, grad {}, moments {}",
                p.len(),
                g.len(),
                m.len()
            );
        }
        let chunk = p.len() / self.coefs.len();
        for (grp, coef) in self.coefs.iter().enumerate() {
            let Some((inv_b1, inv_b2)) = *coef else {
                continue;
            };
            let step = ElementStep {
                scale: self.scale,
                lr: self.lr,
                inv_b1,
                inv_b2,
            };
            let r = grp * chunk..(grp + 1) * chunk;
            let (p, g) = (&mut p[r.clone()], &g[r.clone()]);
            let (m, v) = (&mut m[r.clone()], &mut v[r]);
            // The step is memory-bound and every element is independent: large variables are
            // cut into blocks shared out between the rayon threads (same bits for any count).
            if p.len() >= PARALLEL_MIN && rayon::current_num_threads() > 1 {
                use rayon::prelude::*;
                p.par_chunks_mut(PARALLEL_BLOCK)
                    .zip(g.par_chunks(PARALLEL_BLOCK))
                    .zip(m.par_chunks_mut(PARALLEL_BLOCK))
                    .zip(v.par_chunks_mut(PARALLEL_BLOCK))
                    .for_each(|(((p, g), m), v)| step.run(p, g, m, v));
            } else {
                step.run(p, g, m, v);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `f` run in a rayon pool of `threads` threads.
    fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(f)
    }

    fn var(vals: &[f32], dims: &[usize]) -> Var {
        Var::from_tensor(&Tensor::from_slice(vals, dims, &Device::Cpu).unwrap()).unwrap()
    }

    /// The tensor-op Adam this kernel replaced (kept here as the oracle).
    fn reference_step(
        p: &Tensor,
        g: &Tensor,
        m: &mut Tensor,
        v: &mut Tensor,
        step: i32,
        lr: f64,
    ) -> Tensor {
        let bias1 = 1.0 - Adam::BETA1.powi(step);
        let bias2 = 1.0 - Adam::BETA2.powi(step);
        *m = ((&*m * Adam::BETA1).unwrap() + (g * (1.0 - Adam::BETA1)).unwrap()).unwrap();
        *v = ((&*v * Adam::BETA2).unwrap() + (g.sqr().unwrap() * (1.0 - Adam::BETA2)).unwrap())
            .unwrap();
        let m_hat = (&*m / bias1).unwrap();
        let v_hat = (&*v / bias2).unwrap();
        let adjusted = (m_hat / (v_hat.sqrt().unwrap() + Adam::EPS).unwrap()).unwrap();
        (p - (adjusted * lr).unwrap()).unwrap()
    }

    #[test]
    fn fused_step_matches_the_tensor_op_form_bit_for_bit() {
        let x = var(&[0.5, -1.0, 2.0, 0.0], &[4]);
        let mut adam = Adam::new(vec![("x".into(), x.clone())], 1e-2).unwrap();
        let mut p = x.as_tensor().copy().unwrap();
        let mut m = p.zeros_like().unwrap();
        let mut v = p.zeros_like().unwrap();
        for step in 1..=5 {
            let loss = (x.as_tensor().sqr().unwrap() * 3.0)
                .unwrap()
                .sum_all()
                .unwrap();
            let grads = loss.backward().unwrap();
            let g = grads.get(x.as_tensor()).unwrap().clone();
            p = reference_step(&p, &g, &mut m, &mut v, step, 1e-2);
            adam.step(&grads, 1.0).unwrap();
            assert_eq!(
                x.as_tensor().to_vec1::<f32>().unwrap(),
                p.to_vec1::<f32>().unwrap()
            );
        }
    }

    #[test]
    fn the_wide_vector_loop_gives_the_portable_loops_bits() {
        // 1000 elements (vector bodies and a remainder) of many magnitudes and both signs.
        let n = 1000;
        let g: Vec<f32> = (0..n)
            .map(|i| (i as f32 * 0.37).sin() * 10f32.powi(i as i32 % 13 - 6))
            .collect();
        let start: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
        let (mut p1, mut m1, mut v1) = (start.clone(), vec![0f32; n], vec![0f32; n]);
        let (mut p2, mut m2, mut v2) = (start, vec![0f32; n], vec![0f32; n]);
        for t in 1..=4 {
            let step = ElementStep {
                scale: 0.7,
                lr: 1e-3,
                inv_b1: 1.0 / (1.0 - 0.9f32.powi(t)),
                inv_b2: 1.0 / (1.0 - 0.999f32.powi(t)),
            };
            step.run(&mut p1, &g, &mut m1, &mut v1);
            step.run_portable(&mut p2, &g, &mut m2, &mut v2);
            let bits = |x: &[f32]| x.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&p1), bits(&p2), "params after step {t}");
            assert_eq!(bits(&m1), bits(&m2), "first moments after step {t}");
            assert_eq!(bits(&v1), bits(&v2), "second moments after step {t}");
        }
    }

    #[test]
    fn inactive_groups_are_untouched_and_state_round_trips() {
        let w = var(&[1.0, 2.0, 3.0, 4.0], &[2, 2]);
        let mut adam = Adam::stacked(vec![("w".into(), w.clone())], 0.1, 2).unwrap();
        let loss = w.as_tensor().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        adam.step_groups(&grads, 1.0, &[false, true]).unwrap();
        let after = w.as_tensor().to_vec2::<f32>().unwrap();
        assert_eq!(after[0], vec![1.0, 2.0], "group 0 inactive");
        assert!(after[1][0] < 3.0 && after[1][1] < 4.0);
        assert_eq!(adam.steps(), &[0, 1]);

        let state: HashMap<String, Tensor> = adam.state().unwrap().into_iter().collect();
        let w2 = var(&[0.0; 4], &[2, 2]);
        let mut other = Adam::stacked(vec![("w".into(), w2)], 0.1, 2).unwrap();
        other.load_state(&state).unwrap();
        assert_eq!(other.steps(), &[0, 1]);
        assert_eq!(other.m, adam.m);

        let mut bad = state.clone();
        bad.insert(
            "v.w".into(),
            Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap(),
        );
        let err = other.load_state(&bad).unwrap_err().to_string();
        assert!(err.contains("`v.w`") && err.contains("[3]"), "{err}");
        bad.remove("m.w");
        let err = other.load_state(&bad).unwrap_err().to_string();
        assert!(err.contains("`m.w`") && err.contains("missing"), "{err}");
    }

    /// Several small variables (updated side by side, one of them without a gradient) give the
    /// same bits in a 1- and in a 3-thread pool, and the one without a gradient stays put.
    #[test]
    fn variables_side_by_side_give_the_same_bits_for_any_thread_count() {
        let sizes = [7usize, 130, 1, 64, 300];
        let run = |threads: usize| {
            in_pool(threads, || {
                let vars: Vec<(String, Var)> = sizes
                    .iter()
                    .enumerate()
                    .map(|(k, &n)| {
                        let vals: Vec<f32> = (0..n)
                            .map(|i| ((i * 31 + k * 7) % 53) as f32 / 13.0 - 2.0)
                            .collect();
                        (format!("w{k}"), var(&vals, &[n]))
                    })
                    .collect();
                let mut adam = Adam::new(vars.clone(), 1e-2).unwrap();
                for _ in 0..3 {
                    // w3 takes no part in the loss, so it has no gradient.
                    let mut loss = Tensor::new(0f32, &Device::Cpu).unwrap();
                    for (k, (_, v)) in vars.iter().enumerate().filter(|(k, _)| *k != 3) {
                        let term = (v.as_tensor().sqr().unwrap() * (k + 1) as f64)
                            .unwrap()
                            .sum_all()
                            .unwrap();
                        loss = (loss + term).unwrap();
                    }
                    let grads = loss.backward().unwrap();
                    adam.step(&grads, 1.0).unwrap();
                }
                vars.iter()
                    .map(|(_, v)| v.as_tensor().to_vec1::<f32>().unwrap())
                    .collect::<Vec<_>>()
            })
        };
        let one = run(1);
        assert_eq!(one, run(3));
        let w3: Vec<f32> = (0..64)
            .map(|i| ((i * 31 + 21) % 53) as f32 / 13.0 - 2.0)
            .collect();
        assert_eq!(one[3], w3, "no gradient, no step");
        assert_ne!(one[0][0], -2.0, "the others moved");
    }

    /// A variable large enough for the parallel blocks (two groups, one of them inactive, and a
    /// length that is not a multiple of the block) gives the tensor-op form's bits in a 1- and
    /// in a 3-thread pool.
    #[test]
    fn parallel_blocks_give_the_same_bits_for_any_thread_count() {
        let n = PARALLEL_MIN + PARALLEL_BLOCK / 2 + 3;
        let vals: Vec<f32> = (0..2 * n)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 25.0)
            .collect();
        let run = |threads: usize| {
            in_pool(threads, || {
                let x = var(&vals, &[2, n]);
                let mut adam = Adam::stacked(vec![("x".into(), x.clone())], 1e-2, 2).unwrap();
                for _ in 0..3 {
                    let loss = (x.as_tensor().sqr().unwrap() * 3.0)
                        .unwrap()
                        .sum_all()
                        .unwrap();
                    let grads = loss.backward().unwrap();
                    adam.step_groups(&grads, 1.0, &[true, false]).unwrap();
                }
                x.as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
            })
        };
        let one = run(1);
        assert_eq!(one, run(3));
        assert_eq!(&one[n..], &vals[n..], "group 1 inactive");
        let p = Tensor::from_slice(&vals[..n], n, &Device::Cpu).unwrap();
        let (mut m, mut v) = (p.zeros_like().unwrap(), p.zeros_like().unwrap());
        let mut expect = p.clone();
        for step in 1..=3 {
            let xv = Var::from_tensor(&expect).unwrap();
            let loss = (xv.as_tensor().sqr().unwrap() * 3.0)
                .unwrap()
                .sum_all()
                .unwrap();
            let g = loss
                .backward()
                .unwrap()
                .get(xv.as_tensor())
                .unwrap()
                .clone();
            expect = reference_step(&expect, &g, &mut m, &mut v, step, 1e-2);
        }
        assert_eq!(&one[..n], expect.to_vec1::<f32>().unwrap().as_slice());
    }
}
