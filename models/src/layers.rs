//! Building blocks shared by the networks: convolution + GroupNorm + ReLU units, residual
//! blocks and the configurable feature trunks.
//!
//! GroupNorm stands in for BatchNorm everywhere: reinforcement-learning updates here run on
//! batches of one or a few states, and a norm without running statistics behaves the same
//! when the network picks an action, computes a target and takes a gradient step.

use serde::{Deserialize, Serialize};
use tch::Tensor;
use tch::nn::{self, Module};

/// The feature extractor of the Q-network's two branches and of the Siamese net.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrunkKind {
    /// Four 3×3 convolutions (stride 8, 64 channels): for CPUs and CI. Receptive field
    /// 31 input pixels.
    Small,
    /// `small` followed by two dilated 3×3 convolutions (dilation 2 and 4) at stride 8:
    /// receptive field 127 input pixels (the whole 112² CPU input), for about twice the
    /// small trunk's multiply-adds (the added layers run on the stride-8 map). A push
    /// point's value depends on where the fixture is, a push length and more ahead of it.
    SmallWide,
    /// A ResNet-18 layout (stride 16, 512 channels).
    Resnet18,
    /// A ResNet-34 layout (stride 16, 512 channels): the paper's trunk.
    Resnet34,
}

impl TrunkKind {
    /// Total down-sampling factor from input to feature map.
    pub fn stride(self) -> i64 {
        match self {
            TrunkKind::Small | TrunkKind::SmallWide => 8,
            TrunkKind::Resnet18 | TrunkKind::Resnet34 => 16,
        }
    }

    /// Channels of the feature map.
    pub fn channels(self) -> i64 {
        match self {
            TrunkKind::Small | TrunkKind::SmallWide => 64,
            TrunkKind::Resnet18 | TrunkKind::Resnet34 => 512,
        }
    }

    /// The name used in configs.
    pub fn name(self) -> &'static str {
        match self {
            TrunkKind::Small => "small",
            TrunkKind::SmallWide => "small-wide",
            TrunkKind::Resnet18 => "resnet18",
            TrunkKind::Resnet34 => "resnet34",
        }
    }
}

/// Number of GroupNorm groups for `channels` (at most 8, dividing `channels`).
fn groups_for(channels: i64) -> i64 {
    (1..=8).rev().find(|g| channels % g == 0).unwrap_or(1)
}

/// 3×3 (or k×k) convolution without bias, followed by GroupNorm and optionally ReLU.
#[derive(Debug)]
pub struct ConvNorm {
    conv: nn::Conv2D,
    norm: nn::GroupNorm,
    relu: bool,
}

impl ConvNorm {
    /// A `kernel`×`kernel` convolution from `input` to `output` channels with `stride`.
    pub fn new(
        path: &nn::Path,
        input: i64,
        output: i64,
        kernel: i64,
        stride: i64,
        relu: bool,
    ) -> Self {
        Self::dilated(path, input, output, kernel, stride, 1, relu)
    }

    /// [`ConvNorm::new`] with a dilated kernel (padded to keep the size at stride 1).
    pub fn dilated(
        path: &nn::Path,
        input: i64,
        output: i64,
        kernel: i64,
        stride: i64,
        dilation: i64,
        relu: bool,
    ) -> Self {
        let config = nn::ConvConfig {
            stride,
            padding: dilation * (kernel / 2),
            dilation,
            bias: false,
            ..Default::default()
        };
        Self {
            conv: nn::conv2d(path / "conv", input, output, kernel, config),
            norm: nn::group_norm(
                path / "norm",
                groups_for(output),
                output,
                Default::default(),
            ),
            relu,
        }
    }
}

impl Module for ConvNorm {
    fn forward(&self, xs: &Tensor) -> Tensor {
        let ys = xs.apply(&self.conv).apply(&self.norm);
        if self.relu { ys.relu() } else { ys }
    }
}

/// A ResNet basic block: two 3×3 ConvNorm units and a shortcut.
#[derive(Debug)]
struct BasicBlock {
    first: ConvNorm,
    second: ConvNorm,
    shortcut: Option<ConvNorm>,
}

impl BasicBlock {
    fn new(path: &nn::Path, input: i64, output: i64, stride: i64) -> Self {
        let shortcut = (stride != 1 || input != output)
            .then(|| ConvNorm::new(&(path / "shortcut"), input, output, 1, stride, false));
        Self {
            first: ConvNorm::new(&(path / "conv1"), input, output, 3, stride, true),
            second: ConvNorm::new(&(path / "conv2"), output, output, 3, 1, false),
            shortcut,
        }
    }
}

impl Module for BasicBlock {
    fn forward(&self, xs: &Tensor) -> Tensor {
        let residual = match &self.shortcut {
            Some(shortcut) => xs.apply(shortcut),
            None => xs.shallow_clone(),
        };
        (xs.apply(&self.first).apply(&self.second) + residual).relu()
    }
}

/// A feature trunk of the given kind over `input` channels.
#[derive(Debug)]
pub struct Trunk {
    layers: nn::Sequential,
}

impl Trunk {
    /// Builds the trunk's variables under `path`.
    pub fn new(path: &nn::Path, kind: TrunkKind, input: i64) -> Self {
        let mut layers = nn::seq();
        match kind {
            TrunkKind::Small | TrunkKind::SmallWide => {
                let mut widths = vec![
                    (input, 16, 2, 1),
                    (16, 32, 2, 1),
                    (32, 64, 2, 1),
                    (64, 64, 1, 1),
                ];
                if kind == TrunkKind::SmallWide {
                    widths.extend([(64, 64, 1, 2), (64, 64, 1, 4)]);
                }
                for (i, (from, to, stride, dilation)) in widths.into_iter().enumerate() {
                    layers = layers.add(ConvNorm::dilated(
                        &(path / format!("conv{i}")),
                        from,
                        to,
                        3,
                        stride,
                        dilation,
                        true,
                    ));
                }
            }
            TrunkKind::Resnet18 | TrunkKind::Resnet34 => {
                let blocks: [usize; 4] = if kind == TrunkKind::Resnet18 {
                    [2, 2, 2, 2]
                } else {
                    [3, 4, 6, 3]
                };
                layers = layers
                    .add(ConvNorm::new(&(path / "stem"), input, 64, 7, 2, true))
                    .add_fn(|xs| xs.max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false));
                // Stride 16 in all: the last stage keeps its resolution, as in TO-DQN.
                let stages = [(64, 1), (128, 2), (256, 2), (512, 1)];
                let mut channels = 64;
                for (stage, ((width, stride), count)) in stages.into_iter().zip(blocks).enumerate()
                {
                    for block in 0..count {
                        let block_stride = if block == 0 { stride } else { 1 };
                        layers = layers.add(BasicBlock::new(
                            &(path / format!("layer{}", stage + 1) / block),
                            channels,
                            width,
                            block_stride,
                        ));
                        channels = width;
                    }
                }
            }
        }
        Self { layers }
    }
}

impl Module for Trunk {
    fn forward(&self, xs: &Tensor) -> Tensor {
        xs.apply(&self.layers)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn trunks_have_their_documented_stride_and_width() {
        for kind in [TrunkKind::Small, TrunkKind::SmallWide, TrunkKind::Resnet18] {
            let vs = nn::VarStore::new(Device::Cpu);
            let trunk = Trunk::new(&vs.root(), kind, 3);
            let out = Tensor::zeros([1, 3, 64, 64], (Kind::Float, Device::Cpu)).apply(&trunk);
            let side = 64 / kind.stride();
            assert_eq!(out.size(), vec![1, kind.channels(), side, side], "{kind:?}");
        }
    }

    #[test]
    fn group_count_divides_channels() {
        for c in [1, 3, 16, 24, 64, 100, 512] {
            assert_eq!(c % groups_for(c), 0);
        }
    }
}
