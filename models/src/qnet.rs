//! Ψ_A, the FA-DDQN affordance network: pixel-wise Q-maps for every rotation.
//!
//! For each rotation φ the 6-channel input (RGB-D-S-F) is zero-padded so that rotating it
//! loses no corner, rotated by φ (affine grid + bilinear grid sample) so that the push
//! direction u(φ) points up, split into an RGB trunk and a D-S-F trunk whose feature maps
//! are added, rotated back by −φ, passed through a fully convolutional head, upsampled to the
//! Q-map resolution and cropped to the heightmap's extent. All rotations of a batch of states
//! run in one batched forward pass (optionally in chunks to bound memory).

use std::path::Path;

use fa_ddqn_check::{InvalidField, require};
use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::error::ModelError;
use crate::layers::{ConvNorm, Trunk, TrunkKind};
use crate::weights::{self, ARCHITECTURE_KEY, WeightsFile};

/// Input channels: R, G, B, D, S, F.
pub const INPUT_CHANNELS: i64 = 6;

/// Width of the head's hidden layer.
const HEAD_WIDTH: i64 = 64;

/// Settings of the Q-network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QNetConfig {
    /// Feature trunk of both branches.
    pub trunk: TrunkKind,
    /// Q-map cell side in heightmap pixels: 1 gives the heightmap's own resolution (as in
    /// VPG); 4 gives a 56×56 action grid for a 224² heightmap (coarser, as in TO-DQN).
    pub qmap_downsample: usize,
    /// The heightmap is average-pooled by this factor before the trunks (1: full
    /// resolution, as in the paper; 2 quarters the cost on a CPU). Must divide
    /// `qmap_downsample`.
    pub input_downsample: usize,
    /// At most this many (state, rotation) pairs per forward batch; 0: no limit.
    pub max_batch: usize,
}

impl Default for QNetConfig {
    fn default() -> Self {
        Self {
            trunk: TrunkKind::Small,
            qmap_downsample: 4,
            input_downsample: 1,
            max_batch: 0,
        }
    }
}

/// The geometry a Q-network is built for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QNetGeometry {
    /// Heightmap side in pixels.
    pub heightmap: usize,
    /// The rotation angles φ in degrees, in action order.
    pub angles_deg: Vec<f32>,
}

/// Architecture record stored in weights files.
#[derive(Debug, Serialize)]
struct Architecture<'a> {
    network: &'static str,
    trunk: &'static str,
    qmap_downsample: usize,
    input_downsample: usize,
    heightmap: usize,
    rotations: usize,
    angles_deg: &'a [f32],
}

/// The Q-network with its own variable store.
#[derive(Debug)]
pub struct QNetwork {
    vs: nn::VarStore,
    config: QNetConfig,
    geometry: QNetGeometry,
    padded: i64,
    rgb_trunk: Trunk,
    dsf_trunk: Trunk,
    head_norm: ConvNorm,
    head_hidden: nn::Conv2D,
    head_out: nn::Conv2D,
}

impl QNetwork {
    /// Builds a freshly initialised network on `device`. Initialisation draws from libtorch's
    /// global generator: seed it with `tch::manual_seed` for reproducible runs.
    pub fn new(
        config: &QNetConfig,
        geometry: &QNetGeometry,
        device: Device,
    ) -> Result<Self, ModelError> {
        let f = config.qmap_downsample;
        require(
            f > 0 && geometry.heightmap.is_multiple_of(f),
            "model.qmap_downsample",
            format!(
                "must be a positive divisor of the heightmap side {}, got {f}",
                geometry.heightmap
            ),
        )?;
        let k = config.input_downsample;
        require(
            k > 0 && f.is_multiple_of(k),
            "model.input_downsample",
            format!("must be a positive divisor of model.qmap_downsample ({f}), got {k}"),
        )?;
        require(
            !geometry.angles_deg.is_empty(),
            "sim.rotations",
            "must hold at least one angle, got none",
        )?;
        let padded = padded_side(geometry.heightmap / k, f / k);
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let trunk = config.trunk;
        let width = trunk.channels();
        let conv1x1 = |name: &str, i, o, init: Option<nn::Init>| {
            let mut config = nn::ConvConfig::default();
            if let Some(init) = init {
                config.ws_init = init;
                config.bs_init = init;
            }
            nn::conv2d(&root / name, i, o, 1, config)
        };
        let net = Self {
            rgb_trunk: Trunk::new(&(&root / "rgb_trunk"), trunk, 3),
            dsf_trunk: Trunk::new(&(&root / "dsf_trunk"), trunk, 3),
            head_norm: ConvNorm::new(&(&root / "head_norm"), width, width, 1, 1, true),
            head_hidden: conv1x1("head_hidden", width, HEAD_WIDTH, None),
            // Zero output layer: every Q-value starts at 0, the value of doing nothing.
            head_out: conv1x1("head_out", HEAD_WIDTH, 1, Some(nn::Init::Const(0.0))),
            vs,
            config: config.clone(),
            geometry: geometry.clone(),
            padded: padded as i64,
        };
        Ok(net)
    }

    /// The variable store (for optimisers and weight copies).
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// The variable store, mutably.
    pub fn var_store_mut(&mut self) -> &mut nn::VarStore {
        &mut self.vs
    }

    /// The settings it was built with.
    pub fn config(&self) -> &QNetConfig {
        &self.config
    }

    /// The geometry it was built for.
    pub fn geometry(&self) -> &QNetGeometry {
        &self.geometry
    }

    /// Number of rotations.
    pub fn rotations(&self) -> usize {
        self.geometry.angles_deg.len()
    }

    /// Side of the Q-map in cells.
    pub fn qmap_side(&self) -> usize {
        self.geometry.heightmap / self.config.qmap_downsample
    }

    /// The device the variables live on.
    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// The architecture string written to and checked in weights files.
    pub fn architecture(&self) -> String {
        let record = Architecture {
            network: "fa-ddqn-qnet",
            trunk: self.config.trunk.name(),
            qmap_downsample: self.config.qmap_downsample,
            input_downsample: self.config.input_downsample,
            heightmap: self.geometry.heightmap,
            rotations: self.rotations(),
            angles_deg: &self.geometry.angles_deg,
        };
        serde_json::to_string(&record).unwrap_or_default()
    }

    fn check_states(&self, states: &Tensor) -> Result<(), ModelError> {
        let n = self.geometry.heightmap as i64;
        let size = states.size();
        if size.len() != 4 || size[1] != INPUT_CHANNELS || size[2] != n || size[3] != n {
            return Err(ModelError::Shape {
                what: "states",
                got: size,
                expected: format!("[batch, {INPUT_CHANNELS}, {n}, {n}]"),
            });
        }
        Ok(())
    }

    /// Q-maps of `states[i]` at rotation index `rotations[i]`: `[N, 6, H, H]` → `[N, A, A]`
    /// with `A` the Q-map side.
    pub fn forward_pairs(
        &self,
        states: &Tensor,
        rotations: &[usize],
    ) -> Result<Tensor, ModelError> {
        self.check_states(states)?;
        let n = states.size()[0];
        if rotations.len() as i64 != n {
            return Err(ModelError::Shape {
                what: "rotations",
                got: vec![rotations.len() as i64],
                expected: format!("one rotation index per state ({n})"),
            });
        }
        if let Some((i, &bad)) = rotations
            .iter()
            .enumerate()
            .find(|&(_, &r)| r >= self.rotations())
        {
            return Err(ModelError::Argument(InvalidField::new(
                format!("rotations[{i}]"),
                format!(
                    "index {bad} is out of range for {} rotations",
                    self.rotations()
                ),
            )));
        }
        let angles: Vec<f32> = rotations
            .iter()
            .map(|&r| self.geometry.angles_deg[r])
            .collect();
        Ok(self.forward_prepared(&self.prepare(states), &angles))
    }

    /// Q-maps of every state at every rotation: `[B, 6, H, H]` → `[B, R, A, A]`.
    ///
    /// Each state is pooled and padded once, then copied per rotation: the same values as
    /// copying first (every copy is pooled alike), at 1/R of the pooling and with copies of
    /// the pooled planes (a quarter of the input's at `input_downsample = 2`).
    pub fn forward_all(&self, states: &Tensor) -> Result<Tensor, ModelError> {
        self.check_states(states)?;
        let b = states.size()[0];
        let r = self.rotations() as i64;
        let repeated = self.prepare(states).repeat_interleave_self_int(r, 0, None);
        let angles: Vec<f32> = (0..b)
            .flat_map(|_| self.geometry.angles_deg.iter().copied())
            .collect();
        let maps = self.forward_prepared(&repeated, &angles);
        let a = self.qmap_side() as i64;
        Ok(maps.reshape([b, r, a, a]))
    }

    /// States `[N, 6, H, H]` as the trunks take them before rotation: average-pooled by
    /// `input_downsample`, zero-padded to the padded side.
    fn prepare(&self, states: &Tensor) -> Tensor {
        let k = self.config.input_downsample as i64;
        let states = if k > 1 {
            states.avg_pool2d([k, k], [k, k], [0, 0], false, true, None)
        } else {
            states.shallow_clone()
        };
        let (_, pad) = self.pooled_side_and_pad();
        states.constant_pad_nd([pad, pad, pad, pad])
    }

    /// The pooled input's side and the zero padding on each side of it.
    fn pooled_side_and_pad(&self) -> (i64, i64) {
        let h = self.geometry.heightmap as i64 / self.config.input_downsample as i64;
        (h, (self.padded - h) / 2)
    }

    /// Q-maps of [`prepare`](Self::prepare)d states, `prepared[i]` at `angles_deg[i]`, through
    /// the network `max_batch` states at a time.
    fn forward_prepared(&self, prepared: &Tensor, angles_deg: &[f32]) -> Tensor {
        let n = prepared.size()[0];
        let chunk = if self.config.max_batch == 0 {
            n.max(1)
        } else {
            self.config.max_batch as i64
        };
        let mut outputs = Vec::new();
        let mut start = 0;
        while start < n {
            let len = chunk.min(n - start);
            let part = prepared.narrow(0, start, len);
            let part_angles = &angles_deg[start as usize..(start + len) as usize];
            outputs.push(self.forward_rotated(&part, part_angles));
            start += len;
        }
        Tensor::cat(&outputs, 0)
    }

    fn forward_rotated(&self, padded: &Tensor, angles_deg: &[f32]) -> Tensor {
        let k = self.config.input_downsample as i64;
        let (h, pad) = self.pooled_side_and_pad();
        let rotated = rotate(padded, angles_deg, false);
        let features = rotated.narrow(1, 0, 3).apply(&self.rgb_trunk)
            + rotated.narrow(1, 3, 3).apply(&self.dsf_trunk);
        let features = rotate(&features, angles_deg, true);
        let q = features
            .apply(&self.head_norm)
            .apply(&self.head_hidden)
            .relu()
            .apply(&self.head_out);
        let f = self.config.qmap_downsample as i64 / k;
        let up = self.padded / f;
        let side = h / f;
        let offset = pad / f;
        q.upsample_bilinear2d([up, up], false, None, None)
            .narrow(2, offset, side)
            .narrow(3, offset, side)
            .squeeze_dim(1)
    }

    /// Saves the weights (safetensors, architecture in the metadata) to `path`.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let metadata = [(ARCHITECTURE_KEY.to_string(), self.architecture())].into();
        weights::save(path, &self.vs, &[], &metadata)
    }

    /// Serialises the weights into safetensors bytes (for broadcasting).
    pub fn to_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let metadata = [(ARCHITECTURE_KEY.to_string(), self.architecture())].into();
        let tensors: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        weights::to_bytes(&tensors, &metadata)
    }

    /// Loads weights written by [`save`](Self::save) for the same architecture.
    pub fn load(&mut self, path: &Path) -> Result<(), ModelError> {
        self.load_file(&WeightsFile::read(path)?, path)
    }

    /// Loads weights from safetensors bytes; `origin` names them in errors.
    pub fn load_bytes(&mut self, bytes: &[u8], origin: &Path) -> Result<(), ModelError> {
        self.load_file(&WeightsFile::parse(bytes, origin)?, origin)
    }

    fn load_file(&mut self, file: &WeightsFile, origin: &Path) -> Result<(), ModelError> {
        file.check_architecture(&self.architecture(), origin)?;
        file.load_into(&mut self.vs, origin)
    }
}

/// The smallest padded side ≥ `side`·√2 that is a multiple of 32 and keeps the crop aligned
/// to Q-map cells of `cell` pixels.
fn padded_side(side: usize, cell: usize) -> usize {
    let mut padded = (side as f64 * std::f64::consts::SQRT_2).ceil() as usize;
    while !padded.is_multiple_of(32) || !(padded - side).is_multiple_of(2 * cell) {
        padded += 1;
    }
    padded
}

/// Rotates each image of `images` `[N, C, H, W]` about its centre so that content along the
/// push direction u(φ) ends up along u(0) (or back, with `inverse`). Zeros fill the corners.
pub fn rotate(images: &Tensor, angles_deg: &[f32], inverse: bool) -> Tensor {
    let sign = if inverse { -1.0 } else { 1.0 };
    let theta: Vec<f32> = angles_deg
        .iter()
        .flat_map(|&deg| {
            let (s, c) = (sign * deg).to_radians().sin_cos();
            // Output pixel (x right, y down) samples the input at R(φ)·(x, y) written in
            // image axes: world y points up, so the world rotation's sine changes sign.
            [c, s, 0.0, -s, c, 0.0]
        })
        .collect();
    let n = angles_deg.len() as i64;
    let theta = Tensor::from_slice(&theta)
        .reshape([n, 2, 3])
        .to_device(images.device())
        .to_kind(images.kind());
    let grid = Tensor::affine_grid_generator(&theta, images.size(), false);
    images.grid_sampler(&grid, 0, 0, false)
}

/// The best valid action of each state: `q` is `[B, R, A, A]`, `valid` is `[B, A, A]` (the
/// same cells for every rotation) or `[B, R, A, A]` (bool).
/// Returns `(rotation, cell)` per state, or `None` where no cell is valid.
pub fn argmax_valid(q: &Tensor, valid: &Tensor) -> Vec<Option<(usize, usize)>> {
    let (b, r, a) = (q.size()[0], q.size()[1], q.size()[2]);
    let cells = a * a;
    let valid = if valid.dim() == 3 {
        valid.unsqueeze(1).expand_as(q)
    } else {
        valid.shallow_clone()
    };
    let masked = q.masked_fill(&valid.logical_not(), f64::NEG_INFINITY);
    let flat = masked.reshape([b, r * cells]);
    let best = flat.argmax(1, false);
    let any = valid.reshape([b, r * cells]).any_dim(1, false);
    (0..b)
        .map(|i| {
            any.int64_value(&[i]).ne(&0).then(|| {
                let idx = best.int64_value(&[i]);
                ((idx / cells) as usize, (idx % cells) as usize)
            })
        })
        .collect()
}

/// `Kind::Float` zeros of `[batch, 6, side, side]` on `device` (tests, benches).
pub fn zero_states(batch: i64, side: usize, device: Device) -> Tensor {
    Tensor::zeros(
        [batch, INPUT_CHANNELS, side as i64, side as i64],
        (Kind::Float, device),
    )
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn geometry() -> QNetGeometry {
        QNetGeometry {
            heightmap: 64,
            angles_deg: vec![0.0, 45.0, 90.0],
        }
    }

    #[test]
    fn padding_keeps_corners_and_cell_alignment() {
        assert_eq!(padded_side(224, 1), 320);
        assert_eq!(padded_side(224, 4), 320);
        for (side, cell) in [(224, 2), (224, 8), (64, 4), (100, 5)] {
            let p = padded_side(side, cell);
            assert!(p as f64 >= side as f64 * 2f64.sqrt());
            assert_eq!(p % 32, 0);
            assert_eq!((p - side) % (2 * cell), 0);
        }
    }

    #[test]
    fn output_shapes_follow_the_q_map_resolution() {
        tch::manual_seed(0);
        let config = QNetConfig::default();
        let net = QNetwork::new(&config, &geometry(), Device::Cpu).unwrap();
        let all = net.forward_all(&zero_states(2, 64, Device::Cpu)).unwrap();
        assert_eq!(all.size(), vec![2, 3, 16, 16]);
        let pairs = net
            .forward_pairs(&zero_states(2, 64, Device::Cpu), &[2, 0])
            .unwrap();
        assert_eq!(pairs.size(), vec![2, 16, 16]);
        let halved = QNetConfig {
            input_downsample: 2,
            ..config
        };
        let net = QNetwork::new(&halved, &geometry(), Device::Cpu).unwrap();
        let all = net.forward_all(&zero_states(1, 64, Device::Cpu)).unwrap();
        assert_eq!(all.size(), vec![1, 3, 16, 16]);
    }

    #[test]
    fn chunked_and_whole_batches_agree() {
        tch::manual_seed(1);
        let mut config = QNetConfig::default();
        let states = Tensor::rand([2, 6, 64, 64], (Kind::Float, Device::Cpu));
        let whole = QNetwork::new(&config, &geometry(), Device::Cpu).unwrap();
        let expected = whole.forward_all(&states).unwrap();
        config.max_batch = 2;
        let mut chunked = QNetwork::new(&config, &geometry(), Device::Cpu).unwrap();
        weights::copy_variables(whole.var_store(), chunked.var_store_mut()).unwrap();
        let got = chunked.forward_all(&states).unwrap();
        assert!(expected.allclose(&got, 1e-5, 1e-5, false));
    }

    /// forward_all pools and pads each state once before its per-rotation copies; the Q-maps
    /// are those of copying the raw states first (each copy pooled alike), bit for bit.
    #[test]
    fn every_rotation_from_one_pooling_is_every_copy_pooled() {
        tch::manual_seed(2);
        for k in [1, 2] {
            let config = QNetConfig {
                input_downsample: k,
                ..QNetConfig::default()
            };
            let net = QNetwork::new(&config, &geometry(), Device::Cpu).unwrap();
            // The output layer starts at zero: weights drawn at random so the maps are not.
            tch::no_grad(|| {
                for (_, mut var) in net.var_store().variables() {
                    let _ = var.uniform_(-0.5, 0.5);
                }
            });
            let states = Tensor::rand([2, 6, 64, 64], (Kind::Float, Device::Cpu));
            let r = net.rotations();
            let copies = states.repeat_interleave_self_int(r as i64, 0, None);
            let rotations: Vec<usize> = (0..2).flat_map(|_| 0..r).collect();
            let expected = net.forward_pairs(&copies, &rotations).unwrap();
            let got = net.forward_all(&states).unwrap();
            assert!(got.abs().sum(Kind::Double).double_value(&[]) > 0.0);
            assert!(
                got.reshape_as(&expected).equal(&expected),
                "input_downsample {k}"
            );
        }
    }

    #[test]
    fn wrong_shapes_and_rotations_are_errors() {
        let net = QNetwork::new(&QNetConfig::default(), &geometry(), Device::Cpu).unwrap();
        let err = net
            .forward_all(&zero_states(1, 32, Device::Cpu))
            .unwrap_err()
            .to_string();
        assert!(err.contains("states has shape [1, 6, 32, 32]"), "{err}");
        let err = net
            .forward_pairs(&zero_states(1, 64, Device::Cpu), &[3])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(
                "invalid argument: `rotations[0]`: index 3 is out of range for 3 rotations"
            ),
            "{err}"
        );
        let bad = QNetConfig {
            qmap_downsample: 5,
            ..QNetConfig::default()
        };
        let err = QNetwork::new(&bad, &geometry(), Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(
                "invalid network config: `model.qmap_downsample`: must be a positive divisor of \
                 the heightmap side 64, got 5"
            ),
            "{err}"
        );
        let bad = QNetConfig {
            input_downsample: 3,
            ..QNetConfig::default()
        };
        let err = QNetwork::new(&bad, &geometry(), Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`model.input_downsample`: must be a positive divisor of model.qmap_downsample (4), got 3"),
            "{err}"
        );
    }

    #[test]
    fn rotate_then_rotate_back_preserves_a_centred_pattern() {
        let mut image = vec![0f32; 64 * 64];
        for r in 24..40 {
            for c in 28..36 {
                image[r * 64 + c] = 1.0;
            }
        }
        let x = Tensor::from_slice(&image).reshape([1, 1, 64, 64]);
        for angle in [0.0f32, 30.0, 45.0, 90.0] {
            let back = rotate(&rotate(&x, &[angle], false), &[angle], true);
            let err = (&back - &x).abs().mean(Kind::Float).double_value(&[]);
            assert!(err < 0.02, "angle {angle}: mean error {err}");
        }
        // 90°: a vertical bar becomes horizontal.
        let turned = rotate(&x, &[90.0], false);
        let at = |t: &Tensor, r: i64, c: i64| t.double_value(&[0, 0, r, c]);
        assert!(at(&turned, 32, 27) > 0.9 && at(&turned, 24, 32) < 0.1);
    }

    #[test]
    fn rotation_brings_the_push_direction_to_up() {
        // A dot one step along u(φ) from the centre (world axes: x right, y up) must land
        // straight above the centre after rotating by φ.
        let side = 65i64;
        let centre = 32.0f32;
        for angle in [30.0f32, 90.0] {
            let (ux, uy) = (-(angle.to_radians().sin()), angle.to_radians().cos());
            let (col, row) = (centre + 20.0 * ux, centre - 20.0 * uy);
            let mut image = vec![0f32; (side * side) as usize];
            for dr in -1..=1 {
                for dc in -1..=1 {
                    let (r, c) = (row.round() as i64 + dr, col.round() as i64 + dc);
                    image[(r * side + c) as usize] = 1.0;
                }
            }
            let x = Tensor::from_slice(&image).reshape([1, 1, side, side]);
            let turned = rotate(&x, &[angle], false);
            let (value, index) = turned.flatten(0, -1).max_dim(0, false);
            let index = index.int64_value(&[]);
            assert!(value.double_value(&[]) > 0.3);
            let (r, c) = (index / side, index % side);
            assert!(
                (c - 32).abs() <= 1 && (r - 12).abs() <= 1,
                "angle {angle}: ({r}, {c})"
            );
        }
    }

    #[test]
    fn save_then_load_gives_identical_q_maps_and_other_architectures_are_refused() {
        tch::manual_seed(2);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("q.safetensors");
        let net = QNetwork::new(&QNetConfig::default(), &geometry(), Device::Cpu).unwrap();
        net.save(&path).unwrap();
        let states = Tensor::rand([1, 6, 64, 64], (Kind::Float, Device::Cpu));
        let mut other = QNetwork::new(&QNetConfig::default(), &geometry(), Device::Cpu).unwrap();
        other.load(&path).unwrap();
        let a = net.forward_all(&states).unwrap();
        let b = other.forward_all(&states).unwrap();
        assert!(a.equal(&b));

        let resnet = QNetConfig {
            trunk: TrunkKind::Resnet18,
            ..QNetConfig::default()
        };
        let mut wrong = QNetwork::new(&resnet, &geometry(), Device::Cpu).unwrap();
        let err = wrong.load(&path).unwrap_err().to_string();
        assert!(
            err.contains("q.safetensors") && err.contains("architecture"),
            "{err}"
        );

        std::fs::write(&path, b"garbage").unwrap();
        let err = other.load(&path).unwrap_err().to_string();
        assert!(err.contains("not a readable safetensors"), "{err}");
    }
}
