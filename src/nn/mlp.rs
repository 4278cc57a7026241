//! A multi-layer perceptron over flat parameter buffers, with an explicit backward pass.
//!
//! Parameters live in one contiguous `Vec<f32>` per network, laid out layer by layer as
//! (weight `[out, in]` row-major, bias `[out]`), the PyTorch/candle convention. That makes the
//! optimiser and the Polyak average single fused loops over one slice ([`super::Adam`],
//! [`super::polyak()`]), and lets a checkpoint name every tensor (`{prefix}.{layer}.weight`).
//!
//! The forward pass stores the post-activations on a [`Tape`]; [`Mlp::backward`] computes
//! the parameter gradient and/or the input gradient from it. Biases are added in the same pass
//! as the activation, bias gradients are column sums in one pass (not a strided reduction), and
//! the ReLU derivative is a mask applied in place. Where the CPU allows, both are applied by the
//! layer's product to each tile before it is stored ([`super::gemm::gemm_then`]).
//!
//! [`Mlp::forward_tensor`] runs the same network as a candle graph, differentiable with
//! respect to its input (for users who need `∂/∂x` in candle, such as an actor loss written in
//! candle).

use super::Parallel;
use super::gemm::{Epilogue, gemm, gemm_then};
use super::kernels;
use crate::{Error, Result};
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// The hidden-layer nonlinearity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum Activation {
    /// max(0, x), the SAC/WCSAC default.
    #[default]
    Relu,
    /// tanh(x), the CPO/TRPO policy default.
    Tanh,
}

/// The shape of an [`Mlp`]: input size, hidden widths, output size and activation.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MlpSpec {
    /// Input features.
    pub input: usize,
    /// Width of each hidden layer.
    pub hidden: Vec<usize>,
    /// Output features (the last layer is linear).
    pub output: usize,
    /// Hidden nonlinearity.
    pub activation: Activation,
}

impl MlpSpec {
    /// A spec, checked: every size must be at least 1.
    pub fn new(input: usize, hidden: &[usize], output: usize, activation: Activation) -> Result<Self> {
        if input == 0 || output == 0 || hidden.contains(&0) {
            return Err(Error::InvalidConfig(format!(
                "network sizes must be at least 1, got input {input}, hidden {hidden:?}, output {output}"
            )));
        }
        Ok(Self { input, hidden: hidden.to_vec(), output, activation })
    }

    fn widths(&self) -> Vec<usize> {
        let mut w = Vec::with_capacity(self.hidden.len() + 2);
        w.push(self.input);
        w.extend_from_slice(&self.hidden);
        w.push(self.output);
        w
    }
}

/// Where one layer lives in an [`Mlp`]'s flat parameter buffer: its weight `[output, input]`
/// row-major at offset `weight`, its bias `[output]` at offset `bias`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layer {
    /// Input features.
    pub input: usize,
    /// Output features.
    pub output: usize,
    /// Offset of the weight.
    pub weight: usize,
    /// Offset of the bias.
    pub bias: usize,
}

/// A fully connected network with flat parameters. See the module documentation.
///
/// ```
/// use tailsafe::nn::{Activation, Mlp, MlpSpec, Tape};
/// use tailsafe::envs::Rng;
/// let spec = MlpSpec::new(3, &[16, 16], 1, Activation::Relu)?;
/// let net = Mlp::new(spec, &mut Rng::seed_from(0));
/// let mut tape = Tape::default();
/// let x = [0.1f32, -0.2, 0.3, 0.0, 0.5, 1.0]; // a batch of 2 rows
/// let y = net.forward(&x, 2, &mut tape).to_vec();
/// assert_eq!(y.len(), 2);
/// // the gradient of sum(y) with respect to the parameters and the input
/// let mut grads = vec![0.0; net.num_params()];
/// let mut dx = vec![0.0; x.len()];
/// net.backward(&x, &mut tape, &[1.0, 1.0], Some(&mut grads), Some(&mut dx));
/// assert!(grads.iter().any(|g| *g != 0.0));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    spec: MlpSpec,
    layers: Vec<Layer>,
    params: Vec<f32>,
}

/// The activations of one forward pass (reused between calls: no allocation once warm).
#[derive(Clone, Debug, Default)]
pub struct Tape {
    batch: usize,
    hidden: Vec<Vec<f32>>,
    output: Vec<f32>,
    scratch: [Vec<f32>; 2],
}

impl Tape {
    /// The batch size of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The output of the last forward pass, `[batch, output]` row-major.
    pub fn output(&self) -> &[f32] {
        &self.output
    }

    /// The post-activations of the hidden layers of the last forward pass: `hidden()[l]` is
    /// `[batch, hidden[l]]` (for forward-mode passes such as CPO's Jacobian-vector product).
    pub fn hidden(&self) -> &[Vec<f32>] {
        &self.hidden
    }
}

/// Check a list of hidden-layer widths: at least one layer, every width ≥ 1; the error names
/// `field` and the value.
pub fn check_hidden(field: &str, hidden: &[usize]) -> Result<()> {
    if hidden.is_empty() || hidden.contains(&0) {
        return Err(Error::InvalidConfig(format!("{field} = {hidden:?}: at least one layer, every width ≥ 1")));
    }
    // Parameters of the hidden layers (input and output widths of at least 1), each held with
    // its gradient and two Adam moments: 16 bytes, before any activation.
    let w: Vec<u128> = hidden.iter().map(|&h| h as u128).collect();
    let weights = w.windows(2).try_fold(w[0] + w[w.len() - 1], |acc, p| acc.checked_add(p[0].checked_mul(p[1])?));
    crate::memory::check(&format!("{field} = {hidden:?}"), weights.and_then(|n| n.checked_mul(16)))
}

/// A uniform `f64` in [0, 1) from the top 53 bits of one `next_u64` (the same draw as
/// `tailsafe_envs::Rng::uniform`).
pub(crate) fn unit_uniform<R: rand::Rng + ?Sized>(rng: &mut R) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

impl Mlp {
    /// A network with PyTorch's default `nn.Linear` initialisation: weights and biases
    /// ~ U(−1/√fan_in, 1/√fan_in) (kaiming-uniform with a = √5), which is what CleanRL and
    /// stable-baselines3 train with.
    ///
    /// Any [`rand::Rng`] initialises it; a uniform draw is the top 53 bits of one `next_u64`.
    pub fn new<R: rand::Rng + ?Sized>(spec: MlpSpec, rng: &mut R) -> Self {
        let widths = spec.widths();
        let mut layers = Vec::with_capacity(widths.len() - 1);
        let mut offset = 0;
        for pair in widths.windows(2) {
            let (input, output) = (pair[0], pair[1]);
            layers.push(Layer { input, output, weight: offset, bias: offset + input * output });
            offset += input * output + output;
        }
        let mut params = vec![0.0f32; offset];
        for layer in &layers {
            let bound = 1.0 / (layer.input as f64).sqrt();
            for p in &mut params[layer.weight..layer.bias + layer.output] {
                *p = (-bound + 2.0 * bound * unit_uniform(rng)) as f32;
            }
        }
        Self { spec, layers, params }
    }

    /// The network's shape.
    pub fn spec(&self) -> &MlpSpec {
        &self.spec
    }

    /// The layers, in order, with their offsets in [`Mlp::params`].
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// All parameters, flat, layer by layer (weight then bias).
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// All parameters, mutably (for optimisers and Polyak averaging).
    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// Input features.
    pub fn input_dim(&self) -> usize {
        self.spec.input
    }

    /// Output features.
    pub fn output_dim(&self) -> usize {
        self.spec.output
    }

    /// Floating-point operations of one forward pass on `batch` rows (GEMMs only).
    pub fn forward_flops(&self, batch: usize) -> f64 {
        self.layers.iter().map(|l| 2.0 * (batch * l.input * l.output) as f64).sum()
    }

    /// Forward pass of `batch` rows of `x` (`[batch, input]` row-major), recording the
    /// activations on `tape`; returns the output `[batch, output]`.
    ///
    /// # Shapes
    /// `x`: `[batch, input]`; result: `[batch, output]`.
    pub fn forward<'t>(&self, x: &[f32], batch: usize, tape: &'t mut Tape) -> &'t [f32] {
        debug_assert_eq!(x.len(), batch * self.spec.input, "Mlp::forward: input length");
        let n_hidden = self.layers.len() - 1;
        tape.batch = batch;
        tape.hidden.resize_with(n_hidden, Vec::new);
        for (l, layer) in self.layers.iter().enumerate() {
            let (done, rest) = tape.hidden.split_at_mut(l.min(n_hidden));
            let input: &[f32] = if l == 0 { x } else { &done[l - 1] };
            let out: &mut Vec<f32> = if l == n_hidden { &mut tape.output } else { &mut rest[0] };
            out.resize(batch * layer.output, 0.0);
            let w = &self.params[layer.weight..layer.bias];
            let b = &self.params[layer.bias..layer.bias + layer.output];
            let epilogue = match (l < n_hidden).then_some(self.spec.activation) {
                None => Epilogue::Bias(b),
                Some(Activation::Relu) => Epilogue::BiasRelu(b),
                Some(Activation::Tanh) => Epilogue::BiasTanh(b),
            };
            gemm_then(batch, layer.output, layer.input, input, w, true, out, epilogue);
        }
        &tape.output
    }

    /// Backward pass through the forward pass recorded on `tape` (made from the same `x`).
    ///
    /// `d_output` is ∂L/∂output. When `grads` is given, ∂L/∂params is written into it
    /// (overwritten, not accumulated); when `d_input` is given, ∂L/∂x is written into it.
    /// Skipping what is not needed skips its GEMMs (an actor loss needs only ∂/∂x of a critic).
    ///
    /// # Shapes
    /// `x`: `[batch, input]`; `d_output`: `[batch, output]`; `grads`: `[num_params]`;
    /// `d_input`: `[batch, input]`.
    pub fn backward(
        &self,
        x: &[f32],
        tape: &mut Tape,
        d_output: &[f32],
        grads: Option<&mut [f32]>,
        d_input: Option<&mut [f32]>,
    ) {
        self.backward_on(x, tape, d_output, grads, d_input, None);
    }

    /// [`Mlp::backward`] with each layer's parameter gradient (dW = dzᵀ·input) and input
    /// gradient (dz·W) computed side by side on the two lanes of `parallel`: a single network's
    /// backward pass then uses both cores. The result is identical to [`Mlp::backward`].
    pub fn backward_parallel(
        &self,
        x: &[f32],
        tape: &mut Tape,
        d_output: &[f32],
        grads: Option<&mut [f32]>,
        d_input: Option<&mut [f32]>,
        parallel: &Parallel,
    ) {
        self.backward_on(x, tape, d_output, grads, d_input, Some(parallel));
    }

    fn backward_on(
        &self,
        x: &[f32],
        tape: &mut Tape,
        d_output: &[f32],
        mut grads: Option<&mut [f32]>,
        mut d_input: Option<&mut [f32]>,
        parallel: Option<&Parallel>,
    ) {
        let batch = tape.batch;
        debug_assert_eq!(x.len(), batch * self.spec.input, "Mlp::backward: input length");
        debug_assert_eq!(d_output.len(), batch * self.spec.output, "Mlp::backward: d_output length");
        debug_assert!(grads.as_ref().is_none_or(|g| g.len() == self.params.len()));
        debug_assert!(d_input.as_ref().is_none_or(|d| d.len() == x.len()));
        let Tape { hidden, scratch, .. } = tape;
        let [s0, s1] = scratch;
        // dz: ∂L/∂(pre-activation) of the current layer; starts as d_output (the last layer is linear).
        let mut dz_is_output = true;
        let mut cur = 0usize;
        for l in (0..self.layers.len()).rev() {
            let layer = self.layers[l];
            let input: &[f32] = if l == 0 { x } else { &hidden[l - 1] };
            let (dz, next): (&[f32], &mut Vec<f32>) = if dz_is_output {
                (d_output, &mut *s0)
            } else if cur == 0 {
                (&s0[..], &mut *s1)
            } else {
                (&s1[..], &mut *s0)
            };
            let dz = &dz[..batch * layer.output];
            let w = &self.params[layer.weight..layer.bias];
            // Parameter gradient: dW = dzᵀ·input, db = column sums of dz.
            let param_grad = |g: &mut [f32]| {
                let (gw, gb) = g[layer.weight..layer.bias + layer.output].split_at_mut(layer.input * layer.output);
                gemm(layer.output, layer.input, batch, dz, true, input, false, gw, false);
                kernels::column_sums(dz, gb);
            };
            if l == 0 {
                // The first layer's input gradient is ∂L/∂x itself (no activation below it).
                let input_grad =
                    |dx: &mut [f32]| gemm(batch, layer.input, layer.output, dz, false, w, false, dx, false);
                match (grads.as_deref_mut(), d_input.as_deref_mut(), parallel) {
                    (Some(g), Some(dx), Some(p)) => {
                        p.join(|| param_grad(g), || input_grad(dx));
                    }
                    (g, dx, _) => {
                        if let Some(g) = g {
                            param_grad(g);
                        }
                        if let Some(dx) = dx {
                            input_grad(dx);
                        }
                    }
                }
                break;
            }
            // Input gradient, then through the previous layer's activation, in place.
            let activation = self.spec.activation;
            let h = &hidden[l - 1];
            let hidden_grad = |next: &mut Vec<f32>| {
                next.resize(batch * layer.input, 0.0);
                let epilogue = match activation {
                    Activation::Relu => Epilogue::ReluMask(h),
                    Activation::Tanh => Epilogue::TanhMask(h),
                };
                gemm_then(batch, layer.input, layer.output, dz, w, false, next, epilogue);
            };
            match (grads.as_deref_mut(), parallel) {
                (Some(g), Some(p)) => {
                    p.join(|| param_grad(g), || hidden_grad(next));
                }
                (Some(g), None) => {
                    param_grad(g);
                    hidden_grad(next);
                }
                (None, _) => {
                    if d_input.is_none() {
                        break;
                    }
                    hidden_grad(next);
                }
            }
            cur = if dz_is_output { 0 } else { 1 - cur };
            dz_is_output = false;
        }
    }

    /// The same network as a candle graph: `x` `[batch, input]` → `[batch, output]`,
    /// differentiable with respect to `x` (the parameters enter as constants).
    pub fn forward_tensor(&self, x: &Tensor) -> Result<Tensor> {
        let device = x.device();
        let n_hidden = self.layers.len() - 1;
        let mut h = x.clone();
        for (l, layer) in self.layers.iter().enumerate() {
            let w = Tensor::from_slice(&self.params[layer.weight..layer.bias], (layer.output, layer.input), device)?;
            let b = Tensor::from_slice(&self.params[layer.bias..layer.bias + layer.output], layer.output, device)?;
            h = h.matmul(&w.t()?)?.broadcast_add(&b)?;
            if l < n_hidden {
                h = match self.spec.activation {
                    Activation::Relu => h.relu()?,
                    Activation::Tanh => h.tanh()?,
                };
            }
        }
        Ok(h)
    }

    /// The parameters as named candle tensors: `{prefix}.{layer}.weight` `[out, in]` and
    /// `{prefix}.{layer}.bias` `[out]` (for safetensors checkpoints and candle-nn interop).
    pub fn tensors(&self, prefix: &str) -> Result<Vec<(String, Tensor)>> {
        let mut out = Vec::with_capacity(2 * self.layers.len());
        for (l, layer) in self.layers.iter().enumerate() {
            let w =
                Tensor::from_slice(&self.params[layer.weight..layer.bias], (layer.output, layer.input), &Device::Cpu)?;
            let b =
                Tensor::from_slice(&self.params[layer.bias..layer.bias + layer.output], layer.output, &Device::Cpu)?;
            out.push((format!("{prefix}.{l}.weight"), w));
            out.push((format!("{prefix}.{l}.bias"), b));
        }
        Ok(out)
    }

    /// Load parameters written by [`Mlp::tensors`] with the same `prefix`; every tensor must be
    /// present with the right shape (errors name the tensor).
    pub fn load_tensors(&mut self, prefix: &str, tensors: &HashMap<String, Tensor>) -> Result<()> {
        let mut params = self.params.clone();
        for (l, layer) in self.layers.iter().enumerate() {
            for (suffix, start, shape) in
                [("weight", layer.weight, vec![layer.output, layer.input]), ("bias", layer.bias, vec![layer.output])]
            {
                let name = format!("{prefix}.{l}.{suffix}");
                let t = tensors.get(&name).ok_or_else(|| Error::Checkpoint(format!("tensor {name} is missing")))?;
                if t.dims() != shape.as_slice() {
                    return Err(Error::Checkpoint(format!(
                        "tensor {name} has shape {:?}, expected {:?}",
                        t.dims(),
                        shape
                    )));
                }
                let values = t.to_dtype(candle_core::DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
                if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                    return Err(Error::Checkpoint(format!("tensor {name} has a non-finite value at {i}")));
                }
                params[start..start + values.len()].copy_from_slice(&values);
            }
        }
        self.params = params;
        Ok(())
    }

    /// Whether every parameter is finite.
    pub fn is_finite(&self) -> bool {
        kernels::all_finite(&self.params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::Rng;
    use candle_core::Var;

    fn net(act: Activation) -> Mlp {
        Mlp::new(MlpSpec::new(4, &[8, 6], 3, act).expect("spec"), &mut Rng::seed_from(1))
    }

    fn batch(n: usize, d: usize, seed: u64) -> Vec<f32> {
        let mut rng = Rng::seed_from(seed);
        (0..n * d).map(|_| rng.uniform_range(-1.0, 1.0) as f32).collect()
    }

    #[test]
    fn forward_and_backward_match_candle_autograd() -> Result<()> {
        for act in [Activation::Relu, Activation::Tanh] {
            let net = net(act);
            let (n, x) = (5, batch(5, 4, 2));
            let weights = batch(5, 3, 3); // loss = sum(weights ⊙ y)
            let mut tape = Tape::default();
            let y = net.forward(&x, n, &mut tape).to_vec();
            let mut grads = vec![0.0; net.num_params()];
            let mut dx = vec![0.0; x.len()];
            net.backward(&x, &mut tape, &weights, Some(&mut grads), Some(&mut dx));

            // candle: the same network with parameters as Vars.
            let dev = Device::Cpu;
            let xv = Var::from_slice(&x, (n, 4), &dev)?;
            let named = net.tensors("net")?;
            let vars: Vec<(String, Var)> =
                named.iter().map(|(k, t)| Ok((k.clone(), Var::from_tensor(t)?))).collect::<Result<_>>()?;
            let mut h = xv.as_tensor().clone();
            for l in 0..3 {
                let w = &vars[2 * l].1;
                let b = &vars[2 * l + 1].1;
                h = h.matmul(&w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?;
                if l < 2 {
                    h = if act == Activation::Relu { h.relu()? } else { h.tanh()? };
                }
            }
            let yc = h.flatten_all()?.to_vec1::<f32>()?;
            for (a, b) in y.iter().zip(&yc) {
                assert!((a - b).abs() < 1e-5, "forward {a} vs {b}");
            }
            let loss = (h * Tensor::from_slice(&weights, (n, 3), &dev)?)?.sum_all()?;
            let g = loss.backward()?;
            let mut flat = Vec::new();
            for (_, v) in &vars {
                flat.extend(g.get(v.as_tensor()).expect("grad").flatten_all()?.to_vec1::<f32>()?);
            }
            for (i, (a, b)) in grads.iter().zip(&flat).enumerate() {
                assert!((a - b).abs() < 1e-5, "{act:?} param grad {i}: {a} vs {b}");
            }
            let gx = g.get(xv.as_tensor()).expect("dx").flatten_all()?.to_vec1::<f32>()?;
            for (a, b) in dx.iter().zip(&gx) {
                assert!((a - b).abs() < 1e-5, "input grad {a} vs {b}");
            }
            // forward_tensor is the same function
            let yt = net.forward_tensor(&Tensor::from_slice(&x, (n, 4), &dev)?)?.flatten_all()?.to_vec1::<f32>()?;
            for (a, b) in y.iter().zip(&yt) {
                assert!((a - b).abs() < 1e-5);
            }
        }
        Ok(())
    }

    #[test]
    fn input_gradient_alone_equals_the_full_backward() {
        let net = net(Activation::Relu);
        let x = batch(7, 4, 9);
        let d = batch(7, 3, 10);
        let mut tape = Tape::default();
        net.forward(&x, 7, &mut tape);
        let mut dx_full = vec![0.0; x.len()];
        let mut grads = vec![0.0; net.num_params()];
        net.backward(&x, &mut tape, &d, Some(&mut grads), Some(&mut dx_full));
        let mut dx = vec![0.0; x.len()];
        net.backward(&x, &mut tape, &d, None, Some(&mut dx));
        assert_eq!(dx, dx_full);
    }

    #[test]
    fn tensors_round_trip_and_bad_checkpoints_are_named() -> Result<()> {
        let a = net(Activation::Relu);
        let mut b = Mlp::new(a.spec().clone(), &mut Rng::seed_from(99));
        assert_ne!(a.params(), b.params());
        let map: HashMap<_, _> = a.tensors("q1")?.into_iter().collect();
        b.load_tensors("q1", &map)?;
        assert_eq!(a.params(), b.params());
        let mut bad = map.clone();
        bad.insert("q1.1.weight".into(), Tensor::zeros((2, 2), candle_core::DType::F32, &Device::Cpu)?);
        let err = b.load_tensors("q1", &bad).expect_err("shape");
        assert!(err.to_string().contains("q1.1.weight has shape [2, 2]"), "{err}");
        bad.remove("q1.1.weight");
        let err = b.load_tensors("q1", &bad).expect_err("missing");
        assert!(err.to_string().contains("q1.1.weight is missing"), "{err}");
        assert_eq!(a.params(), b.params(), "a failed load changes nothing");
        Ok(())
    }

    #[test]
    fn layers_describe_the_flat_layout() {
        let net = Mlp::new(MlpSpec::new(3, &[4, 5], 2, Activation::Tanh).expect("spec"), &mut Rng::seed_from(0));
        let l = net.layers();
        assert_eq!(l[0], Layer { input: 3, output: 4, weight: 0, bias: 12 });
        assert_eq!(l[1], Layer { input: 4, output: 5, weight: 16, bias: 36 });
        assert_eq!(l[2], Layer { input: 5, output: 2, weight: 41, bias: 51 });
        assert_eq!(l[2].bias + l[2].output, net.num_params());
    }

    #[test]
    fn pytorch_default_init_bounds() {
        let n = Mlp::new(MlpSpec::new(4, &[256], 1, Activation::Relu).expect("spec"), &mut Rng::seed_from(0));
        let first = &n.params()[..4 * 256];
        assert!(first.iter().all(|w| w.abs() <= 0.5));
        assert!(first.iter().any(|w| w.abs() > 0.45));
        let second = &n.params()[4 * 256 + 256..4 * 256 + 256 + 256];
        assert!(second.iter().all(|w| w.abs() <= 1.0 / 16.0));
        assert!(n.is_finite());
    }
}
