//! Feed-forward Q-networks loaded from external weights (the PyTorch `nn.Linear` layout of the
//! reference's pretrained policies, spec Appendix B): tensors `l1.weight` [out, in], `l1.bias`
//! [out], `l2.*`, ... in float32, ReLU between layers, identity output. A hidden layer may be
//! followed by a LayerNorm (`ln{k}.weight` γ and `ln{k}.bias` β, ε = 1e-5, before the ReLU), as
//! the PQN learner's networks are. Forward pass and greedy action; the trainable networks are
//! `qnet` and `lnmlp`.

use safetensors::{Dtype, SafeTensors};
use std::path::Path;

/// A network file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("cannot read {path}: {cause}")]
    Io {
        path: String,
        /// the I/O error, in the message (not a `source()`: the message is whole on its own)
        cause: std::io::Error,
    },
    #[error("not a valid safetensors file: {0}")]
    Format(String),
    #[error("tensor `{0}` is missing")]
    Missing(String),
    #[error("tensor `{name}` has dtype {dtype}, expected F32")]
    Dtype { name: String, dtype: String },
    #[error("tensor `{name}` has shape {shape:?}, expected {expected}")]
    Shape {
        name: String,
        shape: Vec<usize>,
        expected: String,
    },
    #[error("input has {got} values, the network takes {expected}")]
    Input { expected: usize, got: usize },
}

/// One dense layer, weight row-major [out][in].
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    /// the LayerNorm's (γ, β) after this layer, before its ReLU
    pub norm: Option<(Vec<f32>, Vec<f32>)>,
}

/// A multilayer perceptron: Dense, [LayerNorm,] ReLU, ..., Dense.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    pub layers: Vec<Dense>,
}

/// A tensor's shape and float32 values.
type Tensor = (Vec<usize>, Vec<f32>);

fn tensor_f32(st: &SafeTensors, name: &str) -> Result<Option<Tensor>, ModelError> {
    let t = match st.tensor(name) {
        Ok(t) => t,
        Err(safetensors::SafeTensorError::TensorNotFound(_)) => return Ok(None),
        Err(e) => return Err(ModelError::Format(e.to_string())),
    };
    if t.dtype() != Dtype::F32 {
        return Err(ModelError::Dtype {
            name: name.into(),
            dtype: format!("{:?}", t.dtype()),
        });
    }
    let data = t
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Ok(Some((t.shape().to_vec(), data)))
}

impl Mlp {
    /// Parse `l1.weight`, `l1.bias`, `l2.weight`, ... until the next layer is absent.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, ModelError> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| ModelError::Format(e.to_string()))?;
        let mut layers: Vec<Dense> = Vec::new();
        for k in 1.. {
            let (wn, bn) = (format!("l{k}.weight"), format!("l{k}.bias"));
            let Some((ws, w)) = tensor_f32(&st, &wn)? else {
                if k == 1 {
                    return Err(ModelError::Missing(wn));
                }
                break;
            };
            let (bs, b) = tensor_f32(&st, &bn)?.ok_or_else(|| ModelError::Missing(bn.clone()))?;
            if ws.len() != 2 {
                return Err(ModelError::Shape {
                    name: wn,
                    shape: ws,
                    expected: "[out, in]".into(),
                });
            }
            let (outputs, inputs) = (ws[0], ws[1]);
            if let Some(prev) = layers.last() {
                if inputs != prev.outputs {
                    return Err(ModelError::Shape {
                        name: wn,
                        shape: ws,
                        expected: format!("[_, {}] (the previous layer's outputs)", prev.outputs),
                    });
                }
            }
            if bs != [outputs] {
                return Err(ModelError::Shape {
                    name: bn,
                    shape: bs,
                    expected: format!("[{outputs}]"),
                });
            }
            let (gn, bn) = (format!("ln{k}.weight"), format!("ln{k}.bias"));
            let norm = match (tensor_f32(&st, &gn)?, tensor_f32(&st, &bn)?) {
                (None, None) => None,
                (Some((gs, g)), Some((bs, b))) => {
                    for (name, shape) in [(&gn, gs), (&bn, bs)] {
                        if shape != [outputs] {
                            return Err(ModelError::Shape {
                                name: name.clone(),
                                shape,
                                expected: format!("[{outputs}]"),
                            });
                        }
                    }
                    Some((g, b))
                }
                (Some(_), None) => return Err(ModelError::Missing(bn)),
                (None, Some(_)) => return Err(ModelError::Missing(gn)),
            };
            layers.push(Dense {
                inputs,
                outputs,
                weight: w,
                bias: b,
                norm,
            });
        }
        if layers.last().is_some_and(|l| l.norm.is_some()) {
            return Err(ModelError::Format(format!(
                "the output layer l{} has a LayerNorm (only hidden layers may)",
                layers.len()
            )));
        }
        Ok(Mlp { layers })
    }

    /// Load a safetensors file.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path).map_err(|cause| ModelError::Io {
            path: path.display().to_string(),
            cause,
        })?;
        Self::from_safetensors(&bytes)
    }

    pub fn inputs(&self) -> usize {
        self.layers[0].inputs
    }

    pub fn outputs(&self) -> usize {
        self.layers.last().map_or(0, |l| l.outputs)
    }

    /// Q-values of `x`, computed in f64 from the f32 weights (as the reference's checks are).
    pub fn forward(&self, x: &[f64]) -> Result<Vec<f64>, ModelError> {
        if x.len() != self.inputs() {
            return Err(ModelError::Input {
                expected: self.inputs(),
                got: x.len(),
            });
        }
        let mut h = x.to_vec();
        for (li, layer) in self.layers.iter().enumerate() {
            let last = li + 1 == self.layers.len();
            h = (0..layer.outputs)
                .map(|o| {
                    let row = &layer.weight[o * layer.inputs..(o + 1) * layer.inputs];
                    layer.bias[o] as f64
                        + row.iter().zip(&h).map(|(&w, &x)| w as f64 * x).sum::<f64>()
                })
                .collect();
            if let Some((gamma, beta)) = &layer.norm {
                let n = h.len() as f64;
                let mean = h.iter().sum::<f64>() / n;
                let var = h.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
                let inv = 1.0 / (var + crate::lnmlp::LAYER_NORM_EPS as f64).sqrt();
                for (k, v) in h.iter_mut().enumerate() {
                    *v = gamma[k] as f64 * ((*v - mean) * inv) + beta[k] as f64;
                }
            }
            if !last {
                for v in h.iter_mut() {
                    *v = v.max(0.0);
                }
            }
        }
        Ok(h)
    }

    /// Index of the first maximal Q-value.
    pub fn greedy(&self, x: &[f64]) -> Result<usize, ModelError> {
        let q = self.forward(x)?;
        Ok(crate::argmax::argmax_first(&q))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garbage_is_rejected_with_a_clear_error() {
        assert!(matches!(
            Mlp::from_safetensors(b"not a file"),
            Err(ModelError::Format(_))
        ));
    }
}
