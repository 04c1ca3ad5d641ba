//! The policy MLP of docs/reference.md#policy, evaluated in plain Rust.
//!
//! 30 -> 64 -> 64 -> 8, ReLU, ReLU, then ACTION_BOUND * tanh. Parameters are one
//! flat vector in the order W1[30x64], b1[64], W2[64x64], b2[64], W3[64x8], b3[8],
//! each W row-major with one row per input (y = x W + b). The learner's tch actor
//! uses the same layout, so a policy moves between processes as 6664 floats.

use std::path::Path;

use anyhow::{bail, Context};
use rand::Rng;
use rand_distr::{Distribution, Normal};

use crate::cli::OrBadInput;
use crate::env::{ACTION_BOUND, ACT_DIM, OBS_DIM};

pub const HIDDEN: usize = 64;

/// (inputs, outputs) of each dense layer, in parameter order.
pub const LAYERS: [(usize, usize); 3] = [(OBS_DIM, HIDDEN), (HIDDEN, HIDDEN), (HIDDEN, ACT_DIM)];

/// Total parameter count: 6664.
pub const PARAM_COUNT: usize = param_count();

const fn param_count() -> usize {
    let mut n = 0;
    let mut k = 0;
    while k < LAYERS.len() {
        n += LAYERS[k].0 * LAYERS[k].1 + LAYERS[k].1;
        k += 1;
    }
    n
}

/// Standard deviation of initial genes.
pub const INIT_STD: f32 = 0.3;

/// Names of the tensors of a safetensors policy file, in parameter order.
pub const TENSOR_NAMES: [&str; 6] = ["w1", "b1", "w2", "b2", "w3", "b3"];
/// The alternative safetensors form: one flat tensor of PARAM_COUNT floats.
pub const FLAT_TENSOR_NAME: &str = "policy";

/// Policy parameters in the flat layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Policy {
    params: Vec<f32>,
}

impl Policy {
    pub fn from_params(params: Vec<f32>) -> anyhow::Result<Policy> {
        if params.len() != PARAM_COUNT {
            bail!("a policy has {PARAM_COUNT} parameters, got {}", params.len());
        }
        Ok(Policy { params })
    }

    /// Genes drawn from N(0, INIT_STD^2).
    pub fn random(rng: &mut impl Rng) -> Policy {
        Policy::random_with_std(rng, INIT_STD)
    }

    /// Genes drawn from N(0, std^2).
    pub fn random_with_std(rng: &mut impl Rng, std: f32) -> Policy {
        let normal = Normal::new(0.0, std).expect("a finite, non-negative std");
        Policy { params: (0..PARAM_COUNT).map(|_| normal.sample(rng)).collect() }
    }

    /// Multiplies the first layer's weights from the observation entries `inputs` by
    /// `factor`: the same policy as one that reads those inputs divided by 1 / factor.
    pub fn scale_input_weights(&mut self, inputs: std::ops::Range<usize>, factor: f32) {
        assert!(inputs.end <= OBS_DIM, "inputs {inputs:?} beyond the {OBS_DIM} observation entries");
        // W1 is row-major with one row of HIDDEN weights per input.
        for w in &mut self.params[inputs.start * HIDDEN..inputs.end * HIDDEN] {
            *w *= factor;
        }
    }

    pub fn params(&self) -> &[f32] {
        &self.params
    }

    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// The action for one observation, in [-ACTION_BOUND, ACTION_BOUND]^8.
    pub fn act(&self, obs: &[f32; OBS_DIM], action: &mut [f32; ACT_DIM]) {
        let mut h1 = [0.0f32; HIDDEN];
        let mut h2 = [0.0f32; HIDDEN];
        let rest = dense(&self.params, obs, &mut h1);
        relu(&mut h1);
        let rest = dense(rest, &h1, &mut h2);
        relu(&mut h2);
        dense(rest, &h2, action);
        for a in action.iter_mut() {
            *a = ACTION_BOUND * a.tanh();
        }
    }

    /// Reads a policy file: raw little-endian f32 (exactly PARAM_COUNT * 4 bytes)
    /// or safetensors (see [`Policy::parse`]). The file is the user's: a missing,
    /// unreadable or malformed one is bad input.
    pub fn load(path: &Path) -> anyhow::Result<Policy> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read policy file {}", path.display())).or_bad_input()?;
        Policy::parse(&bytes).with_context(|| format!("bad policy file {}", path.display())).or_bad_input()
    }

    /// Parses raw little-endian f32, or safetensors holding either one F32 tensor
    /// `policy` of shape [6664] or the six F32 tensors w1 [30,64], b1 [64], w2 [64,64],
    /// b2 [64], w3 [64,8], b3 [8]. Every weight must be finite: one NaN makes every
    /// action NaN, which MuJoCo would integrate into a NaN state.
    pub fn parse(bytes: &[u8]) -> anyhow::Result<Policy> {
        let policy = Policy::parse_any(bytes)?;
        if let Some((i, w)) = policy.params.iter().enumerate().find(|(_, w)| !w.is_finite()) {
            bail!("weight {i} of {PARAM_COUNT} is {w}; a policy's weights must be finite");
        }
        Ok(policy)
    }

    fn parse_any(bytes: &[u8]) -> anyhow::Result<Policy> {
        if bytes.len() == PARAM_COUNT * 4 {
            let params = bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
            return Policy::from_params(params);
        }
        let tensors = safetensors::SafeTensors::deserialize(bytes).map_err(|e| {
            anyhow::anyhow!("neither raw f32 ({} bytes expected, got {}) nor safetensors ({e})", PARAM_COUNT * 4, bytes.len())
        })?;
        let read = |name: &str, shape: &[usize]| -> anyhow::Result<Vec<f32>> {
            let t = tensors.tensor(name).with_context(|| format!("safetensors file has no tensor {name:?}"))?;
            if t.dtype() != safetensors::Dtype::F32 || t.shape() != shape {
                bail!("tensor {name:?} is {:?} {:?}, expected F32 {shape:?}", t.dtype(), t.shape());
            }
            Ok(t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
        };
        if tensors.names().iter().any(|n| *n == FLAT_TENSOR_NAME) {
            return Policy::from_params(read(FLAT_TENSOR_NAME, &[PARAM_COUNT])?);
        }
        let mut params = Vec::with_capacity(PARAM_COUNT);
        for (k, &(fan_in, fan_out)) in LAYERS.iter().enumerate() {
            params.extend(read(TENSOR_NAMES[2 * k], &[fan_in, fan_out])?);
            params.extend(read(TENSOR_NAMES[2 * k + 1], &[fan_out])?);
        }
        Policy::from_params(params)
    }

    /// Raw little-endian f32 bytes, the simplest file form.
    pub fn to_le_bytes(&self) -> Vec<u8> {
        self.params.iter().flat_map(|p| p.to_le_bytes()).collect()
    }
}

/// y = x W + b with W row-major [x.len() x y.len()] and b following it in `params`;
/// returns the parameters after this layer.
fn dense<'a>(params: &'a [f32], x: &[f32], y: &mut [f32]) -> &'a [f32] {
    let (w, rest) = params.split_at(x.len() * y.len());
    let (b, rest) = rest.split_at(y.len());
    y.copy_from_slice(b);
    // Input-major order keeps the inner loop a contiguous axpy the compiler vectorises.
    for (xi, row) in x.iter().zip(w.chunks_exact(y.len())) {
        for (yj, wij) in y.iter_mut().zip(row) {
            *yj += xi * wij;
        }
    }
    rest
}

fn relu(v: &mut [f32]) {
    for x in v {
        *x = x.max(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn layout_has_6664_parameters() {
        assert_eq!(PARAM_COUNT, 30 * 64 + 64 + 64 * 64 + 64 + 64 * 8 + 8);
        assert_eq!(PARAM_COUNT, 6664);
    }

    /// Reference forward written from the flat offsets, with f64 accumulation.
    fn reference_act(p: &[f32], obs: &[f32]) -> Vec<f64> {
        let mut x: Vec<f64> = obs.iter().map(|&v| v as f64).collect();
        let mut off = 0;
        for (k, &(n_in, n_out)) in LAYERS.iter().enumerate() {
            let mut y = vec![0.0f64; n_out];
            for j in 0..n_out {
                let mut s = p[off + n_in * n_out + j] as f64;
                for i in 0..n_in {
                    s += x[i] * p[off + i * n_out + j] as f64;
                }
                y[j] = if k < 2 { s.max(0.0) } else { 30.0 * s.tanh() };
            }
            off += n_in * n_out + n_out;
            x = y;
        }
        x
    }

    #[test]
    fn forward_matches_reference_and_bounds() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let policy = Policy::random(&mut rng);
            let obs: [f32; OBS_DIM] = std::array::from_fn(|_| rng.gen_range(-2.0..2.0));
            let mut act = [0.0; ACT_DIM];
            policy.act(&obs, &mut act);
            let want = reference_act(policy.params(), &obs);
            for (a, w) in act.iter().zip(&want) {
                assert!((*a as f64 - w).abs() < 1e-3, "{a} vs {w}");
                assert!(a.abs() <= ACTION_BOUND);
            }
        }
    }

    #[test]
    fn scaled_input_weights_act_as_scaled_inputs() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let policy = Policy::random_with_std(&mut rng, 0.2);
        let mut scaled = policy.clone();
        scaled.scale_input_weights(0..2, 0.125);
        // Only the two inputs' rows of W1 change.
        let changed: Vec<usize> = (0..PARAM_COUNT).filter(|&i| scaled.params()[i] != policy.params()[i]).collect();
        assert_eq!((changed.first(), changed.last()), (Some(&0), Some(&(2 * HIDDEN - 1))));
        for _ in 0..20 {
            let obs: [f32; OBS_DIM] = std::array::from_fn(|_| rng.gen_range(-20.0..20.0));
            let mut shrunk = obs;
            shrunk[0] *= 0.125;
            shrunk[1] *= 0.125;
            let (mut a, mut b) = ([0.0; ACT_DIM], [0.0; ACT_DIM]);
            scaled.act(&obs, &mut a);
            policy.act(&shrunk, &mut b);
            for (a, b) in a.iter().zip(&b) {
                assert!((a - b).abs() < 1e-3, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn random_genes_have_init_std() {
        let policy = Policy::random(&mut ChaCha8Rng::seed_from_u64(1));
        let n = PARAM_COUNT as f32;
        let mean = policy.params().iter().sum::<f32>() / n;
        let var = policy.params().iter().map(|p| (p - mean).powi(2)).sum::<f32>() / n;
        assert!(mean.abs() < 0.02, "{mean}");
        assert!((var.sqrt() - INIT_STD).abs() < 0.01, "{}", var.sqrt());
    }

    #[test]
    fn file_forms_round_trip() {
        let policy = Policy::random(&mut ChaCha8Rng::seed_from_u64(2));
        assert_eq!(Policy::parse(&policy.to_le_bytes()).unwrap(), policy);

        let bytes: Vec<u8> = policy.to_le_bytes();
        let flat = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![PARAM_COUNT], &bytes).unwrap();
        let file = safetensors::serialize([(FLAT_TENSOR_NAME, flat)], &None).unwrap();
        assert_eq!(Policy::parse(&file).unwrap(), policy);

        let mut views = Vec::new();
        let mut off = 0;
        for (k, &(n_in, n_out)) in LAYERS.iter().enumerate() {
            for (name, shape) in [(TENSOR_NAMES[2 * k], vec![n_in, n_out]), (TENSOR_NAMES[2 * k + 1], vec![n_out])] {
                let len: usize = shape.iter().product::<usize>() * 4;
                views.push((name, safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape, &bytes[off..off + len]).unwrap()));
                off += len;
            }
        }
        let file = safetensors::serialize(views, &None).unwrap();
        assert_eq!(Policy::parse(&file).unwrap(), policy);
    }

    #[test]
    fn bad_files_are_rejected_with_reasons() {
        let err = Policy::parse(&[0u8; 12]).unwrap_err().to_string();
        assert!(err.contains("26656"), "{err}");
        let err = Policy::from_params(vec![0.0; 5]).unwrap_err().to_string();
        assert!(err.contains("6664"), "{err}");
        let mut weights = vec![0.0f32; PARAM_COUNT];
        weights[17] = f32::NAN;
        let bytes: Vec<u8> = weights.iter().flat_map(|w| w.to_le_bytes()).collect();
        let err = Policy::parse(&bytes).unwrap_err().to_string();
        assert!(err.contains("weight 17") && err.contains("NaN") && err.contains("finite"), "{err}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nan.f32");
        std::fs::write(&path, &bytes).unwrap();
        for path in [path, dir.path().join("missing.f32")] {
            let err = Policy::load(&path).unwrap_err();
            assert!(crate::cli::is_bad_input(&err) && format!("{err:#}").contains(path.to_str().unwrap()), "{err:#}");
        }
    }
}
