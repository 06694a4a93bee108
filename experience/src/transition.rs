//! Transitions in their compact stored form.
//!
//! Layout (the wire contract, `proto/fa_ddqn/replay/v1/replay.proto`, has the same): colour
//! as RGB u8, height above the table as little-endian f16 metres, target similarity S and
//! fixture likelihood F as u8 (value/255), the occupancy mask bit-packed. Payloads are
//! reference-counted `Bytes`: a received transition is stored without copying, and sampling
//! hands out clones of the same buffers.

use bytes::Bytes;
use serde::{Deserialize, Serialize};

use fa_ddqn_check::InvalidField;

/// What every transition of a table must look like.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransitionShape {
    /// Heightmap rows.
    pub height: u32,
    /// Heightmap columns.
    pub width: u32,
    /// Number of rotations an action may index.
    pub rotations: u32,
}

impl Default for TransitionShape {
    fn default() -> Self {
        Self {
            height: 224,
            width: 224,
            rotations: 19,
        }
    }
}

impl TransitionShape {
    /// Payload bytes of one observation of this shape (RGB, f16 depth, S, F, packed
    /// occupancy); a transition holds two.
    pub fn observation_bytes(&self) -> u64 {
        let n = u64::from(self.height) * u64::from(self.width);
        3 * n + 2 * n + n + n + n.div_ceil(8)
    }
}

/// One observation in stored form.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `height·width·3` bytes of RGB.
    pub rgb: Bytes,
    /// `height·width` little-endian f16 heights in metres.
    pub depth_f16: Bytes,
    /// `height·width` bytes of S·255.
    pub similarity: Bytes,
    /// `height·width` bytes of F·255.
    pub fixture: Bytes,
    /// `ceil(height·width / 8)` bytes, pixel `i` in bit `i % 8` of byte `i / 8`.
    pub occupancy: Bytes,
}

/// An action on the heightmap grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct GridAction {
    /// Row.
    pub row: u32,
    /// Column.
    pub col: u32,
    /// Rotation index.
    pub rotation: u32,
}

/// One step of experience.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// The observation the action was chosen from.
    pub state: Observation,
    /// The action.
    pub action: GridAction,
    /// Reward (eq. 8), finite.
    pub reward: f32,
    /// The observation after the action.
    pub next_state: Observation,
    /// Whether `next_state` ended the episode.
    pub terminal: bool,
    /// Actor id.
    pub actor: String,
    /// The actor's episode counter.
    pub episode: u64,
    /// Step within the episode.
    pub step: u32,
}

impl Observation {
    /// Packs full-precision channels into the stored form. Slices are row-major with
    /// `height·width` pixels (`rgb` three bytes each).
    pub fn encode(
        height: u32,
        width: u32,
        rgb: &[u8],
        depth_m: &[f32],
        similarity: &[f32],
        fixture: &[f32],
        occupancy: &[bool],
    ) -> Result<Self, InvalidField> {
        let n = height as usize * width as usize;
        let expect = |field: &str, len: usize, want: usize| {
            if len == want {
                Ok(())
            } else {
                Err(InvalidField::new(
                    field,
                    format!("has {len} values, expected {want} for {height}x{width}"),
                ))
            }
        };
        expect("rgb", rgb.len(), 3 * n)?;
        expect("depth", depth_m.len(), n)?;
        expect("similarity", similarity.len(), n)?;
        expect("fixture", fixture.len(), n)?;
        expect("occupancy", occupancy.len(), n)?;
        let depth: Vec<u8> = depth_m
            .iter()
            .flat_map(|&d| half::f16::from_f32(d).to_le_bytes())
            .collect();
        let unit = |v: &[f32]| -> Bytes {
            v.iter()
                .map(|&x| (x.clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect()
        };
        let mut packed = vec![0u8; n.div_ceil(8)];
        for (i, _) in occupancy
            .iter()
            .enumerate()
            .filter(|(_, occupied)| **occupied)
        {
            packed[i / 8] |= 1 << (i % 8);
        }
        Ok(Self {
            height,
            width,
            rgb: Bytes::copy_from_slice(rgb),
            depth_f16: Bytes::from(depth),
            similarity: unit(similarity),
            fixture: unit(fixture),
            occupancy: Bytes::from(packed),
        })
    }

    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.height as usize * self.width as usize
    }

    /// Heights in metres.
    pub fn depth_m(&self) -> Vec<f32> {
        let mut out = vec![0.0; self.depth_f16.len() / 2];
        self.depth_m_into(&mut out);
        out
    }

    /// The heights in metres written into `out` (one per pixel; it must have
    /// `depth_f16.len() / 2` values): the slice conversion of `half`, vectorised where the CPU
    /// converts halves (F16C), exact like the one-value conversion.
    pub fn depth_m_into(&self, out: &mut [f32]) {
        use half::slice::{HalfBitsSliceExt as _, HalfFloatSliceExt as _};
        // In chunks through a stack buffer: no allocation per observation.
        let mut bits = [0u16; 1024];
        for (bytes, out) in self
            .depth_f16
            .chunks(2 * bits.len())
            .zip(out.chunks_mut(bits.len()))
        {
            let bits = &mut bits[..out.len()];
            for (b, pair) in bits.iter_mut().zip(bytes.chunks_exact(2)) {
                *b = u16::from_le_bytes([pair[0], pair[1]]);
            }
            bits.reinterpret_cast::<half::f16>()
                .convert_to_f32_slice(out);
        }
    }

    /// Whether pixel `i` is occupied.
    pub fn occupied(&self, i: usize) -> bool {
        self.occupancy
            .get(i / 8)
            .is_some_and(|b| b & (1 << (i % 8)) != 0)
    }

    /// The payloads in wire order (`rgb`, `depth_f16`, `similarity`, `fixture`,
    /// `occupancy`), as the shared-memory slice lays them out.
    pub fn sections(&self) -> [&Bytes; 5] {
        [
            &self.rgb,
            &self.depth_f16,
            &self.similarity,
            &self.fixture,
            &self.occupancy,
        ]
    }

    /// Bytes held by the payloads.
    pub fn payload_bytes(&self) -> usize {
        self.sections().iter().map(|s| s.len()).sum()
    }
}

impl Transition {
    /// Bytes this transition occupies in memory (payloads plus bookkeeping).
    pub fn memory_bytes(&self) -> u64 {
        (self.state.payload_bytes() + self.next_state.payload_bytes() + self.actor.len() + 64)
            as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoding_packs_occupancy_and_keeps_millimetres() {
        let n = 48;
        let rgb: Vec<u8> = (0..3 * n).map(|i| i as u8).collect();
        let depth: Vec<f32> = (0..n).map(|i| (i % 50) as f32 * 0.002).collect();
        let unit: Vec<f32> = (0..n).map(|i| (i % 7) as f32 / 6.0).collect();
        let occupied: Vec<bool> = (0..n).map(|i| i % 3 == 0).collect();
        let o = Observation::encode(8, 6, &rgb, &depth, &unit, &unit, &occupied).unwrap();
        assert_eq!(o.occupancy.len(), 6);
        assert!(o.occupied(0) && !o.occupied(1) && o.occupied(3));
        assert!(
            (o.depth_m()[10] - 0.02).abs() < 1e-4,
            "f16 keeps millimetres"
        );
        assert_eq!(o.similarity[6], 255);
        assert_eq!(o.payload_bytes(), 3 * n + 2 * n + n + n + 6);
        let shape = TransitionShape {
            height: 8,
            width: 6,
            rotations: 1,
        };
        assert_eq!(shape.observation_bytes(), o.payload_bytes() as u64);
        let err =
            Observation::encode(8, 6, &rgb[1..], &depth, &unit, &unit, &occupied).unwrap_err();
        assert_eq!(err.field, "rgb");
    }
}
