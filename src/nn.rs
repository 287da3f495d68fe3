//! A multilayer perceptron in candle with its own variables: the network of the comfort
//! autoencoder and of the Q-networks. ReLU after every hidden layer, identity at the output,
//! Kaiming-uniform weights drawn from a seed, zero biases.

use candle_core::{DType, Device, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Uniform};

use crate::onnx::{Activation, DenseLayer};

type Result<T> = std::result::Result<T, candle_core::Error>;

/// A trainable MLP.
pub struct Mlp {
    layers: Vec<(Var, Var)>,
    device: Device,
}

impl Mlp {
    /// Layers of the given widths (input first, output last), initialised from `seed`.
    pub fn new(widths: &[usize], seed: u64) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let device = Device::Cpu;
        let mut layers = Vec::new();
        for w in widths.windows(2) {
            let (inputs, outputs) = (w[0], w[1]);
            let bound = (6.0 / inputs as f64).sqrt() / 2.0f64.sqrt();
            let dist = Uniform::new(-bound, bound).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            let weight: Vec<f32> = (0..inputs * outputs).map(|_| dist.sample(&mut rng) as f32).collect();
            let weight = Var::from_tensor(&Tensor::from_vec(weight, (outputs, inputs), &device)?)?;
            let bias = Var::from_tensor(&Tensor::zeros(outputs, DType::F32, &device)?)?;
            layers.push((weight, bias));
        }
        Ok(Self { layers, device })
    }

    /// The device the variables live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.layers.first().map_or(0, |(w, _)| w.as_tensor().dims()[1])
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        self.layers.last().map_or(0, |(w, _)| w.as_tensor().dims()[0])
    }

    /// The output for a `[n, inputs]` batch.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = h.matmul(&w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?;
            if i < last {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// A `[rows, width]` tensor of flat row-major data.
    pub fn tensor(&self, flat: Vec<f32>, width: usize) -> Result<Tensor> {
        let rows = flat.len() / width.max(1);
        Tensor::from_vec(flat, (rows, width), &self.device)
    }

    /// The trainable variables (weights and biases, layer by layer).
    pub fn vars(&self) -> Vec<Var> {
        self.layers.iter().flat_map(|(w, b)| [w.clone(), b.clone()]).collect()
    }

    /// Sets every variable to a copy of `other`'s (same widths), as for a target network.
    pub fn copy_from(&self, other: &Mlp) -> Result<()> {
        for ((w, b), (ow, ob)) in self.layers.iter().zip(&other.layers) {
            w.set(&ow.as_tensor().copy()?)?;
            b.set(&ob.as_tensor().copy()?)?;
        }
        Ok(())
    }

    /// A new network holding a copy of these weights.
    pub fn try_clone(&self) -> Result<Mlp> {
        let layers = self
            .layers
            .iter()
            .map(|(w, b)| Ok((Var::from_tensor(&w.as_tensor().copy()?)?, Var::from_tensor(&b.as_tensor().copy()?)?)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Mlp { layers, device: self.device.clone() })
    }

    /// The layers for ONNX export.
    pub fn dense_layers(&self) -> Result<Vec<DenseLayer>> {
        let last = self.layers.len() - 1;
        self.layers
            .iter()
            .enumerate()
            .map(|(i, (w, b))| {
                let (outputs, inputs) = w.as_tensor().dims2()?;
                Ok(DenseLayer {
                    weight: w.as_tensor().flatten_all()?.to_vec1::<f32>()?,
                    bias: b.as_tensor().to_vec1::<f32>()?,
                    inputs,
                    outputs,
                    activation: if i < last { Activation::Relu } else { Activation::Identity },
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copies_are_independent_and_equal() {
        let a = Mlp::new(&[3, 5, 2], 1).unwrap();
        let b = Mlp::new(&[3, 5, 2], 2).unwrap();
        let x = a.tensor(vec![0.1, -0.2, 0.3, 1.0, 2.0, -3.0], 3).unwrap();
        let out = |m: &Mlp| m.forward(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_ne!(out(&a), out(&b));
        b.copy_from(&a).unwrap();
        assert_eq!(out(&a), out(&b));
        let c = a.try_clone().unwrap();
        a.copy_from(&Mlp::new(&[3, 5, 2], 3).unwrap()).unwrap();
        assert_eq!(out(&c), out(&b));
        assert_eq!((c.inputs(), c.outputs()), (3, 2));
    }
}
