//! Network inputs from stored observations: the one conversion used when acting and when
//! learning, so both see exactly the same (quantised) channels.
use fa_ddqn_experience::Observation;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// ImageNet channel means, as the trunks' usual input normalisation.
const RGB_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations.
const RGB_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// Heights are divided by this (metres), so a 10 cm object reads 1.
pub const DEPTH_SCALE_M: f32 = 0.1;

/// Which channels the network sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InputChannels {
    /// RGB-D-S-F (FA-DDQN).
    Full,
    /// RGB-D only: S and F forced to zero (FA-DDQN-zero, TO-DQN).
    RgbdOnly,
}

/// Which pixels count as valid actions (and carry the occupancy-masked loss of eq. 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionMask {
    /// 𝒢: the union of all object masks (FA-DDQN).
    Occupancy,
    /// The target object only: the occupied pixels of highest similarity S (TO-DQN).
    TargetObject,
}

/// The valid-action mask of `obs` on the heightmap grid, row-major.
pub fn action_mask(obs: &Observation, mask: ActionMask) -> Vec<bool> {
    let occupied: Vec<bool> = (0..obs.pixels()).map(|i| obs.occupied(i)).collect();
    match mask {
        ActionMask::Occupancy => occupied,
        ActionMask::TargetObject => {
            let best = occupied
                .iter()
                .zip(obs.similarity.iter())
                .filter(|(o, _)| **o)
                .map(|(_, &s)| s)
                .max()
                .unwrap_or(0);
            occupied
                .iter()
                .zip(obs.similarity.iter())
                .map(|(&o, &s)| o && s == best)
                .collect()
        }
    }
}

/// The finger's footprint where it descends, in heightmap pixels: the simulator refuses an
/// action whose finger would come down on an object at the push's start `p − d·u(φ)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DescentFootprint {
    /// Push distance d.
    pub push_px: f32,
    /// Finger extent along the push.
    pub along_px: f32,
    /// Finger extent across the push.
    pub across_px: f32,
}

impl DescentFootprint {
    /// Pixel offsets `(row, col)` of the footprint around its centre for rotation `phi_deg`
    /// (half a pixel of margin, so that a doubtful pixel counts as under the finger).
    fn offsets(&self, phi_deg: f32) -> Vec<(i64, i64)> {
        let (s, c) = phi_deg.to_radians().sin_cos();
        let half_along = self.along_px / 2.0 + 0.5;
        let half_across = self.across_px / 2.0 + 0.5;
        let reach = half_along.hypot(half_across).ceil() as i64;
        let mut out = Vec::new();
        for dr in -reach..=reach {
            for dc in -reach..=reach {
                // u(φ) in image axes (col right, row down) is (−sin φ, −cos φ).
                let along = -(dc as f32) * s - dr as f32 * c;
                let across = dc as f32 * c - dr as f32 * s;
                if along.abs() <= half_along && across.abs() <= half_across {
                    out.push((dr, dc));
                }
            }
        }
        out
    }

    /// [`offsets`](Self::offsets) row by row: `(row, first column, last column)`, each row's
    /// columns contiguous (the footprint is a rectangle, convex).
    fn runs(&self, phi_deg: f32) -> Vec<(i64, i64, i64)> {
        let mut runs: Vec<(i64, i64, i64)> = Vec::new();
        // `offsets` goes row by row, columns ascending.
        for (dr, dc) in self.offsets(phi_deg) {
            match runs.last_mut() {
                Some((row, _, last)) if *row == dr => {
                    debug_assert_eq!(dc, *last + 1, "a footprint row with a gap");
                    *last = dc;
                }
                _ => runs.push((dr, dc, dc)),
            }
        }
        runs
    }
}

/// Valid actions per rotation, `angles_deg.len() × pixels` row-major: the pixels of `mask`
/// where, with `footprint`, the finger can come down at the push's start without landing on
/// an occupied pixel. A refused action changes nothing, so a greedy policy that picked one
/// would pick it again; masking them is the invalid-action masking of eq. 4 applied to what
/// the robot can see. Without a footprint every rotation gets `mask` itself.
pub fn valid_actions(
    obs: &Observation,
    mask: ActionMask,
    angles_deg: &[f32],
    footprint: Option<&DescentFootprint>,
) -> Vec<bool> {
    ActionValidity::new(obs, mask, footprint).pixels(angles_deg)
}

/// [`masks_to_grid`] of [`valid_actions`] on a square `obs`, without the pixels in between:
/// a cell is valid as soon as one of its pixels is, so most cells stop at their first pixel
/// (what the learner asks of every next state).
pub fn valid_cells(
    obs: &Observation,
    mask: ActionMask,
    angles_deg: &[f32],
    footprint: Option<&DescentFootprint>,
    cell: usize,
) -> Vec<bool> {
    ActionValidity::new(obs, mask, footprint).cells(angles_deg, cell)
}

/// Which actions of one observation are valid ([`valid_actions`]' definition), worked out
/// once per observation (its action mask, and with a footprint its occupied pixels counted
/// along rows) and asked at the resolution a caller needs: every pixel, the Q-map's cells,
/// or the pixels of one cell (a greedy policy needs the cells and then the pixels of the
/// cell it picked, not all 16 rotations' pixels).
#[derive(Debug)]
pub struct ActionValidity {
    /// The action mask, row-major.
    base: Vec<bool>,
    width: usize,
    /// The footprint and the occupancy it must stay clear of.
    descent: Option<(DescentFootprint, OccupiedRows)>,
}

impl ActionValidity {
    /// The validity of `obs`'s actions under `mask` and, with one, `footprint`.
    pub fn new(obs: &Observation, mask: ActionMask, footprint: Option<&DescentFootprint>) -> Self {
        Self {
            base: action_mask(obs, mask),
            width: obs.width as usize,
            descent: footprint.map(|f| (*f, OccupiedRows::of(obs))),
        }
    }

    /// [`valid_actions`]: per rotation, every pixel.
    pub fn pixels(&self, angles_deg: &[f32]) -> Vec<bool> {
        let Some((footprint, occupied)) = &self.descent else {
            return angles_deg
                .iter()
                .flat_map(|_| self.base.iter().copied())
                .collect();
        };
        let w = self.width;
        let mut valid = Vec::with_capacity(angles_deg.len() * self.base.len());
        if w == 0 {
            return valid;
        }
        for &phi in angles_deg {
            let descent = Descent::new(footprint, phi, occupied);
            for (row, ok_row) in self.base.chunks_exact(w).enumerate() {
                valid.extend(
                    ok_row
                        .iter()
                        .enumerate()
                        .map(|(col, &ok)| ok && descent.clear(row, col)),
                );
            }
        }
        valid
    }

    /// [`valid_cells`]: per rotation, the Q-map cells of `cell`×`cell` pixels (square
    /// observations) that hold a valid pixel, row-major.
    pub fn cells(&self, angles_deg: &[f32], cell: usize) -> Vec<bool> {
        let side = self.width;
        let Some((footprint, occupied)) = &self.descent else {
            let grid = mask_to_grid(&self.base, side, cell);
            return angles_deg
                .iter()
                .flat_map(|_| grid.iter().copied())
                .collect();
        };
        let g = side.checked_div(cell).unwrap_or(0);
        let mut valid = Vec::with_capacity(angles_deg.len() * g * g);
        for &phi in angles_deg {
            let descent = Descent::new(footprint, phi, occupied);
            for i in 0..g * g {
                let (r0, c0) = ((i / g) * cell, (i % g) * cell);
                valid.push((r0..r0 + cell).any(|row| {
                    (c0..c0 + cell)
                        .any(|col| self.base[row * side + col] && descent.clear(row, col))
                }));
            }
        }
        valid
    }

    /// The pixels of Q-map cell `index` (row-major on the grid of `cell`×`cell` pixel cells
    /// of a square observation) at rotation `phi_deg`: `cell`² values, row-major within the
    /// cell, the same as those pixels of [`ActionValidity::pixels`]. An index off the grid
    /// gives no valid pixel.
    pub fn cell_pixels(&self, phi_deg: f32, cell: usize, index: usize) -> Vec<bool> {
        let side = self.width;
        let g = side.checked_div(cell).unwrap_or(0);
        if index >= g * g {
            return vec![false; cell * cell];
        }
        let (r0, c0) = ((index / g) * cell, (index % g) * cell);
        let descent = self
            .descent
            .as_ref()
            .map(|(footprint, occupied)| Descent::new(footprint, phi_deg, occupied));
        (r0..r0 + cell)
            .flat_map(|row| (c0..c0 + cell).map(move |col| (row, col)))
            .map(|(row, col)| {
                self.base[row * side + col] && descent.as_ref().is_none_or(|d| d.clear(row, col))
            })
            .collect()
    }
}

/// The finger's descent at one rotation: whether it comes down clear of every object when
/// the push ends at a pixel. Its start `p − d·u(φ)` has a row that depends on the pixel's
/// row alone and a column on the column, so each is rounded once per line.
struct Descent<'a> {
    runs: Vec<(i64, i64, i64)>,
    start_rows: Vec<i64>,
    start_cols: Vec<i64>,
    occupied: &'a OccupiedRows,
}

impl<'a> Descent<'a> {
    fn new(footprint: &DescentFootprint, phi_deg: f32, occupied: &'a OccupiedRows) -> Self {
        let (s, c) = phi_deg.to_radians().sin_cos();
        // p − d·u(φ) in image axes.
        let (start_dr, start_dc) = (footprint.push_px * c, footprint.push_px * s);
        let starts = |n: i64, d: f32| -> Vec<i64> {
            (0..n).map(|i| (i as f32 + d).round() as i64).collect()
        };
        Self {
            runs: footprint.runs(phi_deg),
            start_rows: starts(occupied.height, start_dr),
            start_cols: starts(occupied.width, start_dc),
            occupied,
        }
    }

    /// Whether the finger lands on no occupied pixel for a push ending at `(row, col)`.
    fn clear(&self, row: usize, col: usize) -> bool {
        let (sr, sc) = (self.start_rows[row], self.start_cols[col]);
        !self
            .runs
            .iter()
            .any(|&(dr, first, last)| self.occupied.any(sr + dr, sc + first, sc + last))
    }
}

/// Occupied pixels counted along each row, so that whether a run of columns holds one is
/// two lookups: [`valid_actions`] asks it for every row of the finger's footprint (a dozen
/// runs where the footprint has a hundred pixels; the CPU configuration's selection spent
/// a fifth of its time on this test pixel by pixel).
#[derive(Debug)]
struct OccupiedRows {
    width: i64,
    height: i64,
    /// `before[r · (width + 1) + c]`: occupied pixels of row `r` left of column `c`.
    before: Vec<u32>,
}

impl OccupiedRows {
    fn of(obs: &Observation) -> Self {
        let (h, w) = (obs.height as usize, obs.width as usize);
        let mut before = Vec::with_capacity(h * (w + 1));
        for r in 0..h {
            let mut count = 0;
            before.push(0);
            for c in 0..w {
                count += u32::from(obs.occupied(r * w + c));
                before.push(count);
            }
        }
        Self {
            width: w as i64,
            height: h as i64,
            before,
        }
    }

    /// Whether row `row` holds an occupied pixel in columns `first..=last`; what lies off
    /// the map is free.
    fn any(&self, row: i64, first: i64, last: i64) -> bool {
        if !(0..self.height).contains(&row) {
            return false;
        }
        let (from, to) = (first.max(0), (last + 1).min(self.width));
        if from >= to {
            return false;
        }
        let at = (row * (self.width + 1)) as usize;
        self.before[at + to as usize] > self.before[at + from as usize]
    }
}

/// One observation's channels as tensors of their stored bytes: RGB `[H, W, 3]`, S and F
/// `[H, W]` each, heights `[H, W, 2]` (each f16's two bytes, read as f16 once stacked into a
/// batch: a protobuf field may start at any byte, and an f16 tensor must not). A quarter of
/// the float input's bytes, and never copied: the tensors are views of the observation's own
/// buffers (the replay's, or a sampled response's), which this keeps alive; a learner stacks these and [`input_batch`]
/// turns the batch into the network's input on its device (a GPU receives bytes, not floats).
#[derive(Debug)]
pub struct StoredPlanes {
    /// `[H, W, 3]` u8, as stored (interleaved).
    rgb: Tensor,
    /// `[H, W, 2]` u8: the little-endian f16 heights in metres, as stored.
    depth: Tensor,
    /// `[H, W]` u8 of S·255 and of F·255; `None` for [`InputChannels::RgbdOnly`].
    sf: Option<[Tensor; 2]>,
    /// The buffers the tensors above view. Declared after them, so dropped after them; the
    /// tensors are private and only read (stacked into a new batch by [`input_batch`]).
    _buffers: Observation,
}

/// The stored planes of `obs` (see [`StoredPlanes`]); S and F are left out for
/// [`InputChannels::RgbdOnly`] (the input then reads zero there).
///
/// # Panics
/// If a buffer does not hold `obs.height × obs.width` values of its plane (an observation
/// decoded by this project always does: the replay's decoders check every length).
pub fn stored_planes(obs: &Observation, channels: InputChannels) -> StoredPlanes {
    let (h, w) = (i64::from(obs.height), i64::from(obs.width));
    let rgb = view(&obs.rgb, &[h, w, 3]);
    let depth = view(&obs.depth_f16, &[h, w, 2]);
    // S and F apart: `input_batch` stacks them straight into the batch (one copy each).
    let sf = (channels == InputChannels::Full)
        .then(|| [&obs.similarity, &obs.fixture].map(|plane| view(plane, &[h, w])));
    StoredPlanes {
        rgb,
        depth,
        sf,
        _buffers: obs.clone(),
    }
}

/// A CPU u8 tensor of `size` over `bytes`, without a copy.
#[allow(unsafe_code)] // libtorch's from_blob: a tensor over memory it does not own
fn view(bytes: &bytes::Bytes, size: &[i64]) -> Tensor {
    let values: i64 = size.iter().product();
    assert_eq!(
        bytes.len() as i64,
        values,
        "a stored plane of {size:?} bytes has {} bytes",
        bytes.len()
    );
    // SAFETY: `bytes` holds exactly the tensor's initialised values (checked above), on the
    // CPU; bytes need no alignment. The memory outlives the tensor: the only caller keeps a
    // clone of the `Bytes` (the same allocation, reference-counted) in the `StoredPlanes`
    // that owns the tensor and drops the tensor first, and never hands the tensor out.
    // Nothing writes through it: `input_batch` only reads it into a new tensor.
    unsafe { Tensor::from_blob(bytes.as_ptr(), size, &[], Kind::Uint8, Device::Cpu) }
}

/// `[B, 6, H, W]` float input of a batch of [`stored_planes`] on `device`: RGB normalised
/// with ImageNet statistics, height / [`DEPTH_SCALE_M`], S and F in `[0, 1]` (zero where left
/// out). The planes move to `device` as stored and the conversion runs there, as whole-batch
/// operations in the order of the per-pixel formula `(v / 255 − mean) / std` (height:
/// `(h / DEPTH_SCALE_M − 0) / 1`, S and F: `(v / 255 − 0) / 1`, both exact identities), each
/// correctly rounded, so the input is bit for bit that formula's (tests hold it to that for
/// every byte value and every f16 height). All of the batch must come from observations of
/// one size.
pub fn input_batch(batch: &[StoredPlanes], device: Device) -> Tensor {
    let stack = |planes: Vec<&Tensor>| Tensor::stack(&planes, 0).to_device(device);
    let rgb = stack(batch.iter().map(|p| &p.rgb).collect())
        .permute([0, 3, 1, 2])
        .to_kind(Kind::Float);
    // Stacked, the heights' bytes lie in a new (aligned) tensor, where they read as f16:
    // `[B, H, W, 2]` u8 is `[B, H, W, 1]` f16. Little-endian as stored, read as the host's
    // f16: every platform libtorch's wheels ship for is little-endian.
    let depth = stack(batch.iter().map(|p| &p.depth).collect())
        .view_dtype(Kind::Half)
        .squeeze_dim(-1)
        .to_kind(Kind::Float)
        .unsqueeze(1);
    let sf = if batch.iter().any(|p| p.sf.is_some()) {
        // S and F of item 0, then of item 1, …: `[2B, H, W]` is `[B, 2, H, W]` in memory.
        // (An item without S and F reads zero there; all items have one size.)
        let size = batch[0].depth.size();
        let (h, w) = (size[0], size[1]);
        let zero = Tensor::zeros([h, w], (Kind::Uint8, Device::Cpu));
        let planes: Vec<&Tensor> = batch
            .iter()
            .flat_map(|p| match &p.sf {
                Some([s, f]) => [s, f],
                None => [&zero, &zero],
            })
            .collect();
        stack(planes)
            .reshape([batch.len() as i64, 2, h, w])
            .to_kind(Kind::Float)
    } else {
        Tensor::zeros_like(&depth).repeat([1, 2, 1, 1])
    };
    let per_channel = |values: [f32; 6]| {
        Tensor::from_slice(&values)
            .reshape([1, 6, 1, 1])
            .to_device(device)
    };
    let [m0, m1, m2] = RGB_MEAN;
    let [s0, s1, s2] = RGB_STD;
    let mut input = Tensor::cat(&[rgb, depth, sf], 1);
    let _ = input.g_div_(&per_channel([
        255.0,
        255.0,
        255.0,
        DEPTH_SCALE_M,
        255.0,
        255.0,
    ]));
    let _ = input.g_sub_(&per_channel([m0, m1, m2, 0.0, 0.0, 0.0]));
    let _ = input.g_div_(&per_channel([s0, s1, s2, 1.0, 1.0, 1.0]));
    input
}

/// `[6, H, W]` float input of one observation ([`input_batch`] of its [`stored_planes`]):
/// the same conversion whether acting or learning.
pub fn state_tensor(obs: &Observation, channels: InputChannels, device: Device) -> Tensor {
    input_batch(&[stored_planes(obs, channels)], device).squeeze_dim(0)
}

/// Per-rotation pixel masks (`rotations × side²`) on the Q-map grid (`rotations × (side/cell)²`).
pub fn masks_to_grid(masks: &[bool], side: usize, cell: usize) -> Vec<bool> {
    masks
        .chunks_exact(side * side)
        .flat_map(|m| mask_to_grid(m, side, cell))
        .collect()
}

/// A pixel mask of a `side`² image on the Q-map grid: a cell of `cell`×`cell` pixels is set
/// when any of its pixels is. Row-major, `(side / cell)²` values.
pub fn mask_to_grid(mask: &[bool], side: usize, cell: usize) -> Vec<bool> {
    let g = side / cell;
    let mut grid = vec![false; g * g];
    if g == 0 {
        return grid;
    }
    for (r, line) in mask.chunks_exact(side).take(g * cell).enumerate() {
        let cells = &mut grid[(r / cell) * g..][..g];
        for (set, pixels) in cells.iter_mut().zip(line.chunks_exact(cell)) {
            *set |= pixels.contains(&true);
        }
    }
    grid
}

/// A `[H, W]` boolean tensor from a row-major mask.
pub fn mask_tensor(mask: &[bool], side: usize, device: Device) -> Tensor {
    let values: Vec<u8> = mask.iter().map(|&m| u8::from(m)).collect();
    Tensor::from_slice(&values)
        .reshape([side as i64, side as i64])
        .to_kind(Kind::Bool)
        .to_device(device)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn observation() -> Observation {
        let n = 4 * 4;
        let mut occupancy = vec![false; n];
        occupancy[5] = true;
        let mut similarity = vec![0.0; n];
        similarity[5] = 1.0;
        Observation::encode(
            4,
            4,
            &vec![255; 3 * n],
            &vec![0.05; n],
            &similarity,
            &vec![0.5; n],
            &occupancy,
        )
        .unwrap()
    }

    #[test]
    fn channels_are_normalised_and_zeroed_on_request() {
        let obs = observation();
        let full = state_tensor(&obs, InputChannels::Full, Device::Cpu);
        assert_eq!(full.size(), vec![6, 4, 4]);
        let red = full.double_value(&[0, 0, 0]);
        assert!((red - (1.0 - 0.485) / 0.229).abs() < 1e-4);
        assert!((full.double_value(&[3, 0, 0]) - 0.5).abs() < 1e-3);
        assert!((full.double_value(&[4, 1, 1]) - 1.0).abs() < 1e-6);
        assert!((full.double_value(&[5, 2, 2]) - 128.0 / 255.0).abs() < 1e-6);
        let zero = state_tensor(&obs, InputChannels::RgbdOnly, Device::Cpu);
        assert_eq!(
            zero.narrow(0, 4, 2)
                .abs()
                .sum(Kind::Float)
                .double_value(&[]),
            0.0
        );
    }

    #[test]
    fn the_input_is_bit_for_bit_the_per_pixel_formula() {
        // Every byte value in every channel, heights across the f16 range used.
        let (side, n) = (32u32, 32 * 32);
        let rgb: Vec<u8> = (0..3 * n).map(|i| (i * 7 % 256) as u8).collect();
        let depth: Vec<f32> = (0..n).map(|i| i as f32 * 1.3e-4).collect();
        let s: Vec<f32> = (0..n).map(|i| (i % 256) as f32 / 255.0).collect();
        let f: Vec<f32> = (0..n).map(|i| ((i * 5) % 256) as f32 / 255.0).collect();
        let obs = Observation::encode(side, side, &rgb, &depth, &s, &f, &vec![false; n]).unwrap();
        let mut want = vec![0f32; 6 * n];
        for (i, px) in obs.rgb.chunks_exact(3).enumerate() {
            for c in 0..3 {
                want[c * n + i] = (f32::from(px[c]) / 255.0 - RGB_MEAN[c]) / RGB_STD[c];
            }
        }
        for (i, b) in obs.depth_f16.chunks_exact(2).enumerate() {
            want[3 * n + i] = half::f16::from_le_bytes([b[0], b[1]]).to_f32() / DEPTH_SCALE_M;
        }
        for i in 0..n {
            want[4 * n + i] = f32::from(obs.similarity[i]) / 255.0;
            want[5 * n + i] = f32::from(obs.fixture[i]) / 255.0;
        }
        let got = state_tensor(&obs, InputChannels::Full, Device::Cpu).flatten(0, -1);
        let got = Vec::<f32>::try_from(&got).unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&want));
    }

    #[test]
    fn heights_are_bit_for_bit_the_per_pixel_formula_over_every_f16() {
        // Every finite f16 bit pattern as a height, through the tensor path and through
        // `to_f32() / DEPTH_SCALE_M`.
        let side = 256u32;
        let values: Vec<half::f16> = (0..=u16::MAX)
            .map(half::f16::from_bits)
            .map(|h| if h.is_finite() { h } else { half::f16::ZERO })
            .collect();
        let depth: Vec<u8> = values.iter().flat_map(|h| h.to_le_bytes()).collect();
        let n = (side * side) as usize;
        let obs = Observation {
            height: side,
            width: side,
            rgb: vec![0; 3 * n].into(),
            depth_f16: depth.into(),
            similarity: vec![0; n].into(),
            fixture: vec![0; n].into(),
            occupancy: vec![0; n / 8].into(),
        };
        let got = state_tensor(&obs, InputChannels::Full, Device::Cpu)
            .get(3)
            .flatten(0, -1);
        let got = Vec::<f32>::try_from(&got).unwrap();
        let want: Vec<f32> = values.iter().map(|h| h.to_f32() / DEPTH_SCALE_M).collect();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&want));
    }

    #[test]
    fn a_batch_is_its_observations_inputs_stacked() {
        let a = observation();
        let b = Observation::encode(
            4,
            4,
            &(0..48).map(|i| (i * 5) as u8).collect::<Vec<_>>(),
            &[0.02; 16],
            &[0.25; 16],
            &[0.75; 16],
            &[true; 16],
        )
        .unwrap();
        for channels in [InputChannels::Full, InputChannels::RgbdOnly] {
            let batch = input_batch(
                &[stored_planes(&a, channels), stored_planes(&b, channels)],
                Device::Cpu,
            );
            let one_by_one = Tensor::stack(
                &[
                    state_tensor(&a, channels, Device::Cpu),
                    state_tensor(&b, channels, Device::Cpu),
                ],
                0,
            );
            assert_eq!(batch.size(), vec![2, 6, 4, 4]);
            assert!(batch.equal(&one_by_one), "{channels:?}");
        }
        // An item without S and F among items with them reads zero there, alone.
        let mixed = input_batch(
            &[
                stored_planes(&a, InputChannels::RgbdOnly),
                stored_planes(&b, InputChannels::Full),
            ],
            Device::Cpu,
        );
        let one_by_one = Tensor::stack(
            &[
                state_tensor(&a, InputChannels::RgbdOnly, Device::Cpu),
                state_tensor(&b, InputChannels::Full, Device::Cpu),
            ],
            0,
        );
        assert!(mixed.equal(&one_by_one));
    }

    #[test]
    fn stored_planes_view_their_buffers_at_any_address() {
        let obs = observation();
        let planes = stored_planes(&obs, InputChannels::Full);
        // Views: the tensors read the observation's own memory.
        assert_eq!(planes.rgb.data_ptr() as usize, obs.rgb.as_ptr() as usize);
        let [s, f] = planes.sf.as_ref().unwrap();
        assert_eq!(s.data_ptr() as usize, obs.similarity.as_ptr() as usize);
        assert_eq!(f.data_ptr() as usize, obs.fixture.as_ptr() as usize);
        let expected = state_tensor(&obs, InputChannels::Full, Device::Cpu).unsqueeze(0);
        // The same heights at an odd address (as a protobuf field may lie): still a view, and
        // the input is the same.
        for offset in [0, 1] {
            let mut buffer = vec![0u8; offset];
            buffer.extend_from_slice(&obs.depth_f16);
            let depth_f16 = bytes::Bytes::from(buffer).slice(offset..);
            let shifted = Observation {
                depth_f16: depth_f16.clone(),
                ..obs.clone()
            };
            let planes = stored_planes(&shifted, InputChannels::Full);
            let viewed = std::ptr::eq(
                planes.depth.data_ptr().cast::<u8>().cast_const(),
                depth_f16.as_ptr(),
            );
            assert!(viewed, "offset {offset}");
            let input = input_batch(&[planes], Device::Cpu);
            assert!(input.equal(&expected), "offset {offset}");
        }
        // The batch owns its values: it outlives the planes and the buffers they viewed.
        let batch = {
            let copy = obs.clone();
            input_batch(&[stored_planes(&copy, InputChannels::Full)], Device::Cpu)
        };
        assert!(batch.equal(&expected));
    }

    #[test]
    #[should_panic(expected = "a stored plane of [4, 4, 2] bytes has 30 bytes")]
    fn a_plane_of_the_wrong_length_is_refused_before_libtorch_reads_it() {
        let obs = observation();
        let short = Observation {
            depth_f16: obs.depth_f16.slice(2..),
            ..obs.clone()
        };
        let _ = stored_planes(&short, InputChannels::Full);
    }

    #[test]
    fn occupancy_grid_marks_any_occupied_pixel() {
        let obs = observation();
        let grid = mask_to_grid(&action_mask(&obs, ActionMask::Occupancy), 4, 2);
        assert_eq!(grid, vec![true, false, false, false]);
    }

    #[test]
    fn actions_whose_finger_would_land_on_an_object_are_invalid() {
        // Two objects on a 32² map: a wall at rows 4..8 and a target at rows 16..24, same
        // columns. At φ = 0 the finger starts d = 10 px below (larger row) the end pixel.
        let side = 32u32;
        let n = (side * side) as usize;
        let occupied: Vec<bool> = (0..n)
            .map(|i| {
                let (r, c) = (i / 32, i % 32);
                (12..20).contains(&c) && ((4..8).contains(&r) || (16..24).contains(&r))
            })
            .collect();
        let obs = Observation::encode(
            side,
            side,
            &[0; 3 * 1024],
            &[0.0; 1024],
            &[0.0; 1024],
            &[0.0; 1024],
            &occupied,
        )
        .unwrap();
        let footprint = DescentFootprint {
            push_px: 10.0,
            along_px: 2.0,
            across_px: 4.0,
        };
        let valid = valid_actions(&obs, ActionMask::Occupancy, &[0.0, 90.0], Some(&footprint));
        let at = |rot: usize, r: usize, c: usize| valid[rot * n + r * 32 + c];
        // End at row 6 (wall): start row 16 lies on the target → refused.
        assert!(!at(0, 6, 15));
        // End at row 22 (target): start row 32 is off the map → fine.
        assert!(at(0, 22, 15));
        // End at row 16 (target's top edge): start row 26 is clear → fine.
        assert!(at(0, 16, 15));
        // φ = 90° pushes left: the finger starts 10 px to the right of the end pixel.
        assert!(at(1, 20, 12), "start col 22 is clear");
        assert!(!at(1, 20, 2), "not occupied at all");
        let plain = valid_actions(&obs, ActionMask::Occupancy, &[0.0, 90.0], None);
        assert_eq!(
            plain.iter().filter(|&&v| v).count(),
            2 * occupied.iter().filter(|&&o| o).count()
        );
    }

    proptest::prop_compose! {
        /// A random square scene: occupancy at a random density (and random similarities),
        /// a finger's footprint, and one to four push directions.
        fn scene()(
            side in 1u32..40,
            seed in proptest::prelude::any::<u64>(),
            density in 0.0f64..1.0,
            push_px in 0.0f32..20.0,
            along_px in 0.0f32..8.0,
            across_px in 0.0f32..12.0,
            angles in proptest::collection::vec(-360.0f32..360.0, 1..5),
        ) -> (Observation, Vec<bool>, DescentFootprint, Vec<f32>) {
            use rand::{Rng as _, SeedableRng as _};
            let n = (side * side) as usize;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let occupied: Vec<bool> = (0..n).map(|_| rng.random_bool(density)).collect();
            let similarity: Vec<f32> = (0..n).map(|_| rng.random_range(0.0..1.0)).collect();
            let obs = Observation::encode(
                side, side, &vec![0; 3 * n], &vec![0.0; n], &similarity, &vec![0.0; n],
                &occupied,
            )
            .unwrap();
            (obs, occupied, DescentFootprint { push_px, along_px, across_px }, angles)
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        /// The row runs give what testing every pixel of the footprint gives.
        #[test]
        fn valid_actions_are_the_footprint_tested_pixel_by_pixel(
            (obs, occupied, footprint, angles) in scene(),
        ) {
            let w = i64::from(obs.width);
            let at = |r: i64, c: i64| {
                (0..w).contains(&r) && (0..w).contains(&c) && occupied[(r * w + c) as usize]
            };
            let mut expected = Vec::new();
            for &phi in &angles {
                let (s, c) = phi.to_radians().sin_cos();
                for i in 0..w * w {
                    let (row, col) = (i / w, i % w);
                    let sr = (row as f32 + footprint.push_px * c).round() as i64;
                    let sc = (col as f32 + footprint.push_px * s).round() as i64;
                    expected.push(
                        occupied[i as usize]
                            && !footprint.offsets(phi).iter().any(|&(dr, dc)| at(sr + dr, sc + dc)),
                    );
                }
            }
            let valid = valid_actions(&obs, ActionMask::Occupancy, &angles, Some(&footprint));
            proptest::prop_assert_eq!(valid, expected);
        }

        /// The cells straight from the observation are the pixels' grid, and one cell's
        /// pixels at one rotation are those pixels of every rotation's pixels, for every cell
        /// of the grid (and none valid off it).
        #[test]
        fn cells_and_a_cells_pixels_are_those_of_the_valid_pixels(
            (obs, _, footprint, angles) in scene(),
            cell in 1usize..9,
            footprinted in proptest::prelude::any::<bool>(),
            target in proptest::prelude::any::<bool>(),
        ) {
            let footprint = footprinted.then_some(&footprint);
            let mask = if target { ActionMask::TargetObject } else { ActionMask::Occupancy };
            let pixels = valid_actions(&obs, mask, &angles, footprint);
            let side = obs.width as usize;
            proptest::prop_assert_eq!(
                valid_cells(&obs, mask, &angles, footprint, cell),
                masks_to_grid(&pixels, side, cell)
            );
            let validity = ActionValidity::new(&obs, mask, footprint);
            let g = side / cell;
            for (rotation, &phi) in angles.iter().enumerate() {
                let of_rotation = &pixels[rotation * side * side..][..side * side];
                for index in 0..g * g {
                    let (r0, c0) = ((index / g) * cell, (index % g) * cell);
                    let expected: Vec<bool> = (r0..r0 + cell)
                        .flat_map(|r| of_rotation[r * side + c0..][..cell].iter().copied())
                        .collect();
                    proptest::prop_assert_eq!(validity.cell_pixels(phi, cell, index), expected);
                }
                proptest::prop_assert!(!validity.cell_pixels(phi, cell, g * g).contains(&true));
            }
        }

        /// A grid cell is set where any of its pixels is; pixels past the last whole cell are
        /// left out.
        #[test]
        fn grid_cells_are_any_of_their_pixels(
            side in 0usize..40,
            cell in 1usize..9,
            seed in proptest::prelude::any::<u64>(),
            density in 0.0f64..0.2,
        ) {
            use rand::{Rng as _, SeedableRng as _};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mask: Vec<bool> = (0..side * side).map(|_| rng.random_bool(density)).collect();
            let g = side / cell;
            let expected: Vec<bool> = (0..g * g)
                .map(|i| {
                    let (gr, gc) = (i / g, i % g);
                    (0..cell).any(|dr| {
                        (0..cell).any(|dc| mask[(gr * cell + dr) * side + gc * cell + dc])
                    })
                })
                .collect();
            proptest::prop_assert_eq!(mask_to_grid(&mask, side, cell), expected);
        }
    }

    #[test]
    fn target_mask_keeps_the_most_similar_occupied_pixels() {
        let n = 9;
        let occupancy = [true, true, false, true, false, false, false, false, true];
        let similarity = [0.2, 0.9, 1.0, 0.9, 0.0, 0.0, 0.0, 0.0, 0.2];
        let obs = Observation::encode(
            3,
            3,
            &[0; 27],
            &[0.0; 9],
            &similarity,
            &[0.5; 9],
            &occupancy,
        )
        .unwrap();
        let mask = action_mask(&obs, ActionMask::TargetObject);
        assert_eq!(mask.len(), n);
        assert_eq!(
            mask,
            [false, true, false, true, false, false, false, false, false]
        );
    }
}
