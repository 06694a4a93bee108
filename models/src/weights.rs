//! Weights files: safetensors with a string metadata header that names the architecture.
//!
//! Every tensor is stored as little-endian `F32` under its var-store name (for example
//! `rgb_trunk.conv0.conv.weight`), so `safetensors.torch.load_file` in Python reads the file
//! as it is. Loading checks the architecture metadata, every name, dtype and shape before it
//! touches the network, so a file of another architecture or a corrupt file is refused with
//! a message naming the file and the first mismatch, and the network keeps its weights.

use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::io::Write;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use tch::{Device, Kind, Tensor, nn};

use crate::error::ModelError;

/// The metadata key holding the architecture description (a JSON object).
pub const ARCHITECTURE_KEY: &str = "fa_ddqn.architecture";

/// Serialises named tensors and metadata into safetensors bytes.
pub fn to_bytes(
    tensors: &[(String, Tensor)],
    metadata: &BTreeMap<String, String>,
) -> Result<Vec<u8>, ModelError> {
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(tensors.len());
    for (name, tensor) in tensors {
        let tensor = tensor
            .to_device(Device::Cpu)
            .to_kind(Kind::Float)
            .contiguous();
        let shape: Vec<usize> = tensor.size().iter().map(|&d| d as usize).collect();
        let values = Vec::<f32>::try_from(tensor.flatten(0, -1))?;
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        owned.push((name.clone(), shape, bytes));
    }
    let views = owned
        .iter()
        .map(|(name, shape, bytes)| {
            TensorView::new(Dtype::F32, shape.clone(), bytes).map(|view| (name.as_str(), view))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| ModelError::weights("<memory>", e.to_string()))?;
    let metadata: HashMap<String, String> = metadata.clone().into_iter().collect();
    safetensors::tensor::serialize(views, &Some(metadata))
        .map_err(|e| ModelError::weights("<memory>", e.to_string()))
}

/// Writes `bytes` to `path` atomically (temporary file, fsync, rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ModelError> {
    let io = |source| ModelError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).map_err(io)?;
    }
    // A name of this process's own, so that two writers of one file never share a
    // temporary (the last rename wins, and each rename moves a complete file).
    let tmp = path.with_extension(format!("tmp.{}", std::process::id()));
    let mut file = fs::File::create(&tmp).map_err(io)?;
    file.write_all(bytes).map_err(io)?;
    file.sync_all().map_err(io)?;
    fs::rename(&tmp, path).map_err(io)
}

/// Saves the variables of `vs` (plus `extra` tensors) to `path` with `metadata`.
pub fn save(
    path: &Path,
    vs: &nn::VarStore,
    extra: &[(String, Tensor)],
    metadata: &BTreeMap<String, String>,
) -> Result<(), ModelError> {
    let mut tensors: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    tensors.extend(extra.iter().map(|(n, t)| (n.clone(), t.shallow_clone())));
    write_atomic(path, &to_bytes(&tensors, &metadata.clone())?)
}

/// A parsed weights file: its metadata and tensors.
#[derive(Debug)]
pub struct WeightsFile {
    /// The string metadata of the header.
    pub metadata: BTreeMap<String, String>,
    /// The tensors by name.
    pub tensors: HashMap<String, Tensor>,
}

impl WeightsFile {
    /// Reads and parses `path`.
    pub fn read(path: &Path) -> Result<Self, ModelError> {
        let bytes = fs::read(path).map_err(|source| ModelError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&bytes, path)
    }

    /// Parses safetensors `bytes`; `origin` names them in errors.
    pub fn parse(bytes: &[u8], origin: &Path) -> Result<Self, ModelError> {
        let corrupt = |e: safetensors::SafeTensorError| {
            ModelError::weights(origin, format!("not a readable safetensors file ({e:?})"))
        };
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(corrupt)?;
        let file = SafeTensors::deserialize(bytes).map_err(corrupt)?;
        let mut tensors = HashMap::new();
        for (name, view) in file.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(ModelError::weights(
                    origin,
                    format!("tensor `{name}` is {:?}, expected F32", view.dtype()),
                ));
            }
            let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
            let tensor = Tensor::f_from_data_size(view.data(), &shape, Kind::Float)?;
            tensors.insert(name, tensor);
        }
        let metadata = header
            .metadata()
            .clone()
            .unwrap_or_default()
            .into_iter()
            .collect();
        Ok(Self { metadata, tensors })
    }

    /// The metadata value under `key`, or an error naming the file.
    pub fn require(&self, key: &str, origin: &Path) -> Result<&str, ModelError> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| ModelError::weights(origin, format!("metadata `{key}` is missing")))
    }

    /// Checks that the architecture metadata equals `expected`.
    pub fn check_architecture(&self, expected: &str, origin: &Path) -> Result<(), ModelError> {
        let found = self.require(ARCHITECTURE_KEY, origin)?;
        if found == expected {
            Ok(())
        } else {
            Err(ModelError::weights(
                origin,
                format!(
                    "was written for architecture {found}, this configuration builds {expected}"
                ),
            ))
        }
    }

    /// Copies every variable of `vs` from this file after checking names and shapes of all
    /// of them first; on error `vs` is left unchanged.
    pub fn load_into(&self, vs: &mut nn::VarStore, origin: &Path) -> Result<(), ModelError> {
        let variables = vs.variables();
        let mut names: Vec<&String> = variables.keys().collect();
        names.sort();
        for name in &names {
            let source = self.tensors.get(*name).ok_or_else(|| {
                ModelError::weights(origin, format!("tensor `{name}` is missing"))
            })?;
            let want = variables[*name].size();
            if source.size() != want {
                return Err(ModelError::weights(
                    origin,
                    format!(
                        "tensor `{name}` has shape {:?}, the network expects {want:?}",
                        source.size()
                    ),
                ));
            }
        }
        tch::no_grad(|| {
            for (name, mut var) in variables {
                var.f_copy_(&self.tensors[&name].to_device(var.device()))?;
            }
            Ok::<(), tch::TchError>(())
        })?;
        Ok(())
    }

    /// Writes the file to `path` atomically, tensors in name order.
    pub fn write(&self, path: &Path) -> Result<(), ModelError> {
        let mut tensors: Vec<(String, Tensor)> = self
            .tensors
            .iter()
            .map(|(k, v)| (k.clone(), v.shallow_clone()))
            .collect();
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        write_atomic(path, &to_bytes(&tensors, &self.metadata)?)
    }

    /// An extra (non-variable) tensor stored under `name`.
    pub fn tensor(&self, name: &str, origin: &Path) -> Result<&Tensor, ModelError> {
        self.tensors
            .get(name)
            .ok_or_else(|| ModelError::weights(origin, format!("tensor `{name}` is missing")))
    }
}

/// Copies all variables of `from` into `to` (same architecture), e.g. the target network.
pub fn copy_variables(from: &nn::VarStore, to: &mut nn::VarStore) -> Result<(), ModelError> {
    let source = from.variables();
    tch::no_grad(|| {
        for (name, mut var) in to.variables() {
            let src = source.get(&name).ok_or_else(|| {
                ModelError::weights("<memory>", format!("variable `{name}` has no counterpart"))
            })?;
            var.f_copy_(src)?;
        }
        Ok(())
    })
}

/// The uniform average of the weights files at `paths` (stochastic weight averaging,
/// Izmailov et al. 2018): every tensor is the mean of its namesakes. The files must hold one
/// architecture (metadata equal to the first file's under [`ARCHITECTURE_KEY`]) and the same
/// tensor names and shapes; the first mismatch is refused naming both files. The metadata of
/// the first file is kept. Only meaningful for networks without running statistics (the
/// trunks use group normalisation).
pub fn average(paths: &[&Path]) -> Result<WeightsFile, ModelError> {
    let (first_path, rest) = paths
        .split_first()
        .ok_or_else(|| ModelError::weights("<average>", "no weights file to average"))?;
    let first = WeightsFile::read(first_path)?;
    let architecture = first.require(ARCHITECTURE_KEY, first_path)?.to_string();
    let mut sums: HashMap<String, Tensor> = first
        .tensors
        .iter()
        .map(|(name, t)| (name.clone(), t.to_kind(Kind::Double)))
        .collect();
    for path in rest {
        let file = WeightsFile::read(path)?;
        file.check_architecture(&architecture, path)?;
        if file.tensors.len() != sums.len() {
            return Err(ModelError::weights(
                path,
                format!(
                    "holds {} tensors, {} holds {}",
                    file.tensors.len(),
                    first_path.display(),
                    sums.len()
                ),
            ));
        }
        for (name, sum) in &mut sums {
            let t = file.tensor(name, path)?;
            if t.size() != sum.size() {
                return Err(ModelError::weights(
                    path,
                    format!(
                        "tensor `{name}` has shape {:?}, {} has {:?}",
                        t.size(),
                        first_path.display(),
                        sum.size()
                    ),
                ));
            }
            *sum += t.to_kind(Kind::Double);
        }
    }
    let n = paths.len() as f64;
    let tensors = sums
        .into_iter()
        .map(|(name, sum)| (name, (sum / n).to_kind(Kind::Float)))
        .collect();
    Ok(WeightsFile {
        metadata: first.metadata,
        tensors,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn bytes_round_trip_keeps_names_shapes_values_and_metadata() {
        let t = Tensor::from_slice(&[1.0f32, -2.5, 3.25, 4.0]).reshape([2, 2]);
        let meta = BTreeMap::from([(ARCHITECTURE_KEY.to_string(), "{\"a\":1}".to_string())]);
        let bytes = to_bytes(&[("layer.weight".to_string(), t.shallow_clone())], &meta).unwrap();
        let file = WeightsFile::parse(&bytes, Path::new("x")).unwrap();
        assert_eq!(file.metadata, meta);
        let back = &file.tensors["layer.weight"];
        assert_eq!(back.size(), vec![2, 2]);
        assert_eq!(
            Vec::<f32>::try_from(back.flatten(0, -1)).unwrap(),
            vec![1.0, -2.5, 3.25, 4.0]
        );
    }

    #[test]
    fn truncated_bytes_are_refused_with_the_file_name() {
        let t = Tensor::ones([8], (Kind::Float, Device::Cpu));
        let bytes = to_bytes(&[("w".to_string(), t)], &BTreeMap::new()).unwrap();
        let err = WeightsFile::parse(&bytes[..bytes.len() - 3], Path::new("w.safetensors"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("w.safetensors") && err.contains("not a readable"),
            "{err}"
        );
    }

    fn write_file(dir: &Path, name: &str, arch: &str, values: &[f32]) -> std::path::PathBuf {
        let meta = BTreeMap::from([(ARCHITECTURE_KEY.to_string(), arch.to_string())]);
        let t = Tensor::from_slice(values);
        let path = dir.join(name);
        write_atomic(&path, &to_bytes(&[("w".to_string(), t)], &meta).unwrap()).unwrap();
        path
    }

    #[test]
    fn average_is_the_mean_of_each_tensor_and_refuses_another_architecture() {
        let dir = tempfile::tempdir().unwrap();
        let a = write_file(dir.path(), "a", "x", &[1.0, 2.0, -3.0]);
        let b = write_file(dir.path(), "b", "x", &[3.0, 2.0, 0.0]);
        let c = write_file(dir.path(), "c", "x", &[2.0, 5.0, 0.0]);
        let mean = average(&[&a, &b, &c]).unwrap();
        assert_eq!(
            Vec::<f32>::try_from(&mean.tensors["w"]).unwrap(),
            vec![2.0, 3.0, -1.0]
        );
        let out = dir.path().join("mean");
        mean.write(&out).unwrap();
        assert_eq!(WeightsFile::read(&out).unwrap().metadata, mean.metadata);
        let other = write_file(dir.path(), "d", "y", &[0.0, 0.0, 0.0]);
        let err = average(&[&a, &other]).unwrap_err().to_string();
        assert!(err.contains("architecture y"), "{err}");
        let short = write_file(dir.path(), "e", "x", &[0.0, 0.0]);
        let err = average(&[&a, &short]).unwrap_err().to_string();
        assert!(err.contains("shape [2]"), "{err}");
        assert!(average(&[]).is_err());
    }
}
