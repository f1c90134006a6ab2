//! Checkpoint files: tensors in safetensors, everything else in a small versioned JSON, both
//! written atomically (temporary file, then rename) so an interrupted write never leaves a
//! half-written checkpoint behind.

use safetensors::{Dtype, SafeTensors};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

/// Version of the checkpoint layout; a file of another version is refused.
pub const FORMAT_VERSION: u32 = 1;

/// A checkpoint that cannot be written or used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {cause}")]
    Io {
        path: String,
        /// the I/O error, in the message (not a `source()`: the message is whole on its own)
        cause: std::io::Error,
    },
    #[error("corrupt checkpoint {path}: {message}")]
    Corrupt { path: String, message: String },
    #[error("checkpoint {path} has format version {found}, this build reads {expected}")]
    Version {
        path: String,
        found: u32,
        expected: u32,
    },
    #[error("checkpoint does not fit: {0}")]
    Mismatch(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |cause| CheckpointError::Io {
        path: path.display().to_string(),
        cause,
    }
}

/// Write `bytes` to `path` via a temporary file in the same folder and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    {
        let mut f = std::fs::File::create(&tmp).map_err(io(&tmp))?;
        f.write_all(bytes).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
    }
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Named f32 tensors, in memory.
pub type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Serialise tensors to safetensors bytes.
pub fn to_safetensors(tensors: &Tensors) -> Vec<u8> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(n, (s, d))| {
            (
                n.clone(),
                s.clone(),
                d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            )
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(Dtype::F32, s.clone(), d)
                    .expect("shape matches data"),
            )
        })
        .collect();
    safetensors::tensor::serialize(views, None).expect("in-memory serialisation cannot fail")
}

/// Read every f32 tensor of a safetensors file.
pub fn read_safetensors(path: &Path) -> Result<Tensors, CheckpointError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let corrupt = |m: String| CheckpointError::Corrupt {
        path: path.display().to_string(),
        message: m,
    };
    let st = SafeTensors::deserialize(&bytes).map_err(|e| corrupt(e.to_string()))?;
    let mut out = Tensors::new();
    for (name, t) in st.tensors() {
        if t.dtype() != Dtype::F32 {
            return Err(corrupt(format!(
                "tensor {name} is {:?}, not F32",
                t.dtype()
            )));
        }
        let data = t
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        out.insert(name, (t.shape().to_vec(), data));
    }
    Ok(out)
}

/// Read a versioned JSON document.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, CheckpointError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let corrupt = |m: String| CheckpointError::Corrupt {
        path: path.display().to_string(),
        message: m,
    };
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| corrupt(e.to_string()))?;
    let found = v
        .get("version")
        .and_then(|x| x.as_u64())
        .ok_or_else(|| corrupt("no format version".into()))? as u32;
    if found != FORMAT_VERSION {
        return Err(CheckpointError::Version {
            path: path.display().to_string(),
            found,
            expected: FORMAT_VERSION,
        });
    }
    serde_json::from_value(v).map_err(|e| corrupt(e.to_string()))
}

/// Take a tensor out of `t`, checking its shape.
pub fn take(t: &mut Tensors, name: &str, shape: &[usize]) -> Result<Vec<f32>, CheckpointError> {
    let (s, d) = t
        .remove(name)
        .ok_or_else(|| CheckpointError::Mismatch(format!("tensor {name} is missing")))?;
    if s != shape {
        return Err(CheckpointError::Mismatch(format!(
            "tensor {name} has shape {s:?}, expected {shape:?}"
        )));
    }
    Ok(d)
}
