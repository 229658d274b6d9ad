//! Seeded parameter initialisation: a candle `VarBuilder` backend that creates missing
//! variables from a ChaCha stream (candle's own `Init` sampling is not seedable on CPU), so a
//! model built twice with one seed has bit-identical weights (design.md "Determinism").

use std::sync::Mutex;

use candle_core::{DType, Device, Shape, Tensor, Var};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Creates variables in `map`, drawing initial values from a seeded RNG in request order.
pub struct SeededInit {
    map: VarMap,
    rng: Mutex<ChaCha8Rng>,
}

impl SeededInit {
    /// A `VarBuilder` (f32, CPU) whose missing variables are created in `map` with `seed`.
    pub fn var_builder(map: &VarMap, seed: u64) -> VarBuilder<'static> {
        let backend = SeededInit {
            map: map.clone(),
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)),
        };
        VarBuilder::from_backend(Box::new(backend), DType::F32, Device::Cpu)
    }

    fn sample(&self, shape: &Shape, init: Init, device: &Device) -> candle_core::Result<Tensor> {
        let n = shape.elem_count();
        let values: Vec<f32> = match init {
            Init::Const(c) => vec![c as f32; n],
            Init::Uniform { lo, up } => {
                let mut rng = self.rng.lock().expect("init rng lock poisoned");
                (0..n)
                    .map(|_| rng.random_range(lo as f32..=up as f32))
                    .collect()
            }
            Init::Randn { mean, stdev } => {
                let mut rng = self.rng.lock().expect("init rng lock poisoned");
                (0..n)
                    .map(|_| {
                        let x: f64 = rng.sample(rand_distr::StandardNormal);
                        (mean + stdev * x) as f32
                    })
                    .collect()
            }
            other => {
                candle_core::bail!("seeded init supports Const, Uniform and Randn, got {other:?}")
            }
        };
        Tensor::from_vec(values, shape.clone(), device)
    }
}

impl SimpleBackend for SeededInit {
    fn get(
        &self,
        s: Shape,
        name: &str,
        h: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let mut data = self.map.data().lock().expect("var map lock poisoned");
        if let Some(var) = data.get(name) {
            if var.shape() != &s {
                candle_core::bail!("shape mismatch on {name}: {s:?} <> {:?}", var.shape())
            }
            return Ok(var.as_tensor().clone());
        }
        let var = Var::from_tensor(&self.sample(&s, h, dev)?.to_dtype(dtype)?)?;
        let tensor = var.as_tensor().clone();
        data.insert(name.to_string(), var);
        Ok(tensor)
    }

    fn get_unchecked(
        &self,
        name: &str,
        _dtype: DType,
        _dev: &Device,
    ) -> candle_core::Result<Tensor> {
        match self
            .map
            .data()
            .lock()
            .expect("var map lock poisoned")
            .get(name)
        {
            Some(var) => Ok(var.as_tensor().clone()),
            None => candle_core::bail!("no variable {name}"),
        }
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.map
            .data()
            .lock()
            .expect("var map lock poisoned")
            .contains_key(name)
    }
}

/// All variables of `map`, sorted by name (deterministic order for norms and optimisers).
pub fn sorted_vars(map: &VarMap) -> Vec<(String, Var)> {
    let data = map.data().lock().expect("var map lock poisoned");
    let mut vars: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}
