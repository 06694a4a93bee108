//! The wire form of the experience types (`fa-ddqn-experience`): conversions from and to
//! the generated protobuf types, with validation at this edge. A received transition's
//! buffers are taken without copying.

use bytes::Bytes;
use fa_ddqn_check::InvalidField;
use fa_ddqn_experience::{GridAction, Observation, Transition, TransitionShape};
use fa_ddqn_proto::replay::v1 as pb;
use prost::Message;

/// Conversions of a [`Transition`] from and to its wire type.
pub trait TransitionWire: Sized {
    /// Validates a wire transition against `shape` and takes its buffers without copying.
    /// Errors name the field, with `field` as the path prefix (e.g. `transition`).
    fn from_proto(
        field: &str,
        t: Option<pb::Transition>,
        shape: &TransitionShape,
    ) -> Result<Self, InvalidField>;

    /// The wire form (payloads shared, not copied).
    fn to_proto(&self) -> pb::Transition;
}

fn observation_from_proto(
    field: &str,
    o: Option<pb::Observation>,
    shape: &TransitionShape,
) -> Result<Observation, InvalidField> {
    let o = o.ok_or_else(|| InvalidField::new(field, "is missing"))?;
    if o.height != shape.height || o.width != shape.width {
        return Err(InvalidField::new(
            format!("{field}.height/width"),
            format!(
                "is {}x{}, the table expects {}x{}",
                o.height, o.width, shape.height, shape.width
            ),
        ));
    }
    let n = o.height as usize * o.width as usize;
    for (name, len, want) in [
        ("rgb", o.rgb.len(), 3 * n),
        ("depth_f16", o.depth_f16.len(), 2 * n),
        ("similarity", o.similarity.len(), n),
        ("fixture", o.fixture.len(), n),
        ("occupancy", o.occupancy.len(), n.div_ceil(8)),
    ] {
        if len != want {
            return Err(InvalidField::new(
                format!("{field}.{name}"),
                format!(
                    "has {len} bytes, expected {want} for {}x{}",
                    o.height, o.width
                ),
            ));
        }
    }
    if let Some(i) = first_non_finite_f16(&o.depth_f16) {
        return Err(InvalidField::new(
            format!("{field}.depth_f16"),
            format!("pixel {i} is not finite"),
        ));
    }
    Ok(Observation {
        height: o.height,
        width: o.width,
        rgb: o.rgb,
        depth_f16: o.depth_f16,
        similarity: o.similarity,
        fixture: o.fixture,
        occupancy: o.occupancy,
    })
}

fn observation_to_proto(o: &Observation) -> pb::Observation {
    pb::Observation {
        height: o.height,
        width: o.width,
        rgb: o.rgb.clone(),
        depth_f16: o.depth_f16.clone(),
        similarity: o.similarity.clone(),
        fixture: o.fixture.clone(),
        occupancy: o.occupancy.clone(),
    }
}

/// The index of the first NaN or infinite value among little-endian f16s, if any.
///
/// An f16 is NaN or infinite exactly when its five exponent bits are all set. The scan reads
/// four values per 64-bit word and tests blocks of words without an early exit (which the
/// compiler vectorises); only a block that holds one is searched value by value.
fn first_non_finite_f16(bytes: &[u8]) -> Option<usize> {
    const BLOCK_BYTES: usize = 128;
    const EXPONENTS: u64 = 0x7C00_7C00_7C00_7C00;
    const LANE_LOW: u64 = 0x0001_0001_0001_0001;
    const LANE_HIGH: u64 = 0x8000_8000_8000_8000;
    // Zero lanes of `rest` are values with every exponent bit set; `rest` never has a
    // lane's top bit set, so the classic has-a-zero-lane test is exact.
    let word_has_one = |word: &[u8]| {
        let mut lanes = [0u8; 8];
        lanes.copy_from_slice(word);
        let rest = (u64::from_le_bytes(lanes) & EXPONENTS) ^ EXPONENTS;
        rest.wrapping_sub(LANE_LOW) & !rest & LANE_HIGH != 0
    };
    let non_finite = |v: &[u8]| u16::from_le_bytes([v[0], v[1]]) & 0x7C00 == 0x7C00;
    let block_has_one = |block: &[u8]| {
        let words = block.chunks_exact(8);
        let tail = words.remainder();
        words.fold(false, |any, w| any | word_has_one(w)) || tail.chunks_exact(2).any(non_finite)
    };
    bytes
        .chunks(BLOCK_BYTES)
        .enumerate()
        .find(|(_, block)| block_has_one(block))
        .and_then(|(b, block)| {
            block
                .chunks_exact(2)
                .position(non_finite)
                .map(|i| b * BLOCK_BYTES / 2 + i)
        })
}

impl TransitionWire for Transition {
    fn from_proto(
        field: &str,
        t: Option<pb::Transition>,
        shape: &TransitionShape,
    ) -> Result<Self, InvalidField> {
        let t = t.ok_or_else(|| InvalidField::new(field, "is missing"))?;
        if !t.reward.is_finite() {
            return Err(InvalidField::new(
                format!("{field}.reward"),
                format!("must be finite, got {}", t.reward),
            ));
        }
        let a = t
            .action
            .ok_or_else(|| InvalidField::new(format!("{field}.action"), "is missing"))?;
        if a.row >= shape.height || a.col >= shape.width {
            return Err(InvalidField::new(
                format!("{field}.action"),
                format!(
                    "pixel ({}, {}) lies outside the {}x{} grid",
                    a.row, a.col, shape.height, shape.width
                ),
            ));
        }
        if a.rotation >= shape.rotations {
            return Err(InvalidField::new(
                format!("{field}.action.rotation"),
                format!(
                    "index {} is out of range for {} rotations",
                    a.rotation, shape.rotations
                ),
            ));
        }
        let state = observation_from_proto(&format!("{field}.state"), t.state, shape)?;
        let next_state =
            observation_from_proto(&format!("{field}.next_state"), t.next_state, shape)?;
        Ok(Self {
            state,
            action: GridAction {
                row: a.row,
                col: a.col,
                rotation: a.rotation,
            },
            reward: t.reward,
            next_state,
            terminal: t.terminal,
            actor: t.actor,
            episode: t.episode,
            step: t.step,
        })
    }

    fn to_proto(&self) -> pb::Transition {
        pb::Transition {
            state: Some(observation_to_proto(&self.state)),
            action: Some(pb::Action {
                row: self.action.row,
                col: self.action.col,
                rotation: self.action.rotation,
            }),
            reward: self.reward,
            next_state: Some(observation_to_proto(&self.next_state)),
            terminal: self.terminal,
            actor: self.actor.clone(),
            episode: self.episode,
            step: self.step,
        }
    }
}

/// `transition` and its wire encoding (`pb::Transition`), the transition's planes re-pointed
/// into the encoding so that one buffer holds both: a table keeps the encoding beside the item
/// at no extra memory and sends it as it is (`EncodedSampledItem`, one chunk per item). Costs
/// one copy of the planes.
pub(crate) fn with_encoding(mut transition: Transition) -> (Transition, Bytes) {
    let encoded = Bytes::from(transition.to_proto().encode_to_vec());
    // prost decodes what it encoded, its `bytes` fields as slices of `encoded`; should it
    // not, the planes stay where they were (correct, only not sharing the buffer).
    if let Ok(wire) = pb::Transition::decode(encoded.clone()) {
        repoint(&mut transition.state, wire.state);
        repoint(&mut transition.next_state, wire.next_state);
    }
    (transition, encoded)
}

/// Each plane of `o` replaced by the same plane decoded from its encoding.
fn repoint(o: &mut Observation, wire: Option<pb::Observation>) {
    let Some(w) = wire else { return };
    for (plane, decoded) in [
        (&mut o.rgb, w.rgb),
        (&mut o.depth_f16, w.depth_f16),
        (&mut o.similarity, w.similarity),
        (&mut o.fixture, w.fixture),
        (&mut o.occupancy, w.occupancy),
    ] {
        if plane.len() == decoded.len() {
            debug_assert_eq!(*plane, decoded);
            *plane = decoded;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fa_ddqn_experience::{GridAction, Observation, Transition};

    pub(crate) fn observation(h: u32, w: u32, seed: u8) -> Observation {
        let n = (h * w) as usize;
        let rgb: Vec<u8> = (0..3 * n).map(|i| (i as u8).wrapping_mul(seed)).collect();
        let depth: Vec<f32> = (0..n).map(|i| (i % 50) as f32 * 0.002).collect();
        let s: Vec<f32> = (0..n).map(|i| (i % 7) as f32 / 6.0).collect();
        let f: Vec<f32> = (0..n).map(|i| (i % 5) as f32 / 4.0).collect();
        let g: Vec<bool> = (0..n).map(|i| i % 3 == 0).collect();
        Observation::encode(h, w, &rgb, &depth, &s, &f, &g).unwrap()
    }

    fn transition(h: u32, w: u32) -> pb::Transition {
        Transition {
            state: observation(h, w, 3),
            action: GridAction {
                row: 1,
                col: 2,
                rotation: 3,
            },
            reward: 0.25,
            next_state: observation(h, w, 5),
            terminal: false,
            actor: "a0".into(),
            episode: 9,
            step: 2,
        }
        .to_proto()
    }

    const SHAPE: TransitionShape = TransitionShape {
        height: 8,
        width: 6,
        rotations: 19,
    };

    #[test]
    fn a_transition_with_its_encoding_is_unchanged_and_its_planes_slices_of_the_encoding() {
        let original = Transition::from_proto("t", Some(transition(8, 6)), &SHAPE).unwrap();
        let (t, encoded) = with_encoding(original.clone());
        assert_eq!(t, original);
        assert_eq!(encoded, t.to_proto().encode_to_vec());
        let range = encoded.as_ptr_range();
        for o in [&t.state, &t.next_state] {
            for plane in [
                &o.rgb,
                &o.depth_f16,
                &o.similarity,
                &o.fixture,
                &o.occupancy,
            ] {
                let inside = plane.as_ptr_range();
                assert!(
                    range.start <= inside.start && inside.end <= range.end,
                    "a plane of {} bytes lies in the encoding",
                    plane.len()
                );
            }
        }
    }

    #[test]
    fn encodes_and_round_trips_through_the_wire_type() {
        let o = observation(8, 6, 3);
        assert_eq!(o.occupancy.len(), 6);
        assert!(o.occupied(0) && !o.occupied(1) && o.occupied(3));
        assert!(
            (o.depth_m()[10] - 0.02).abs() < 1e-4,
            "f16 keeps millimetres"
        );
        let wire = transition(8, 6);
        let t = Transition::from_proto("transition", Some(wire.clone()), &SHAPE).unwrap();
        assert_eq!(t.to_proto(), wire);
    }

    #[test]
    fn validation_names_the_field() {
        let check = |mutate: &dyn Fn(&mut pb::Transition), field: &str| {
            let mut t = transition(8, 6);
            mutate(&mut t);
            let err = Transition::from_proto("transition", Some(t), &SHAPE).unwrap_err();
            assert_eq!(err.field, field, "{err}");
        };
        check(&|t| t.reward = f32::NAN, "transition.reward");
        check(
            &|t| t.state.as_mut().unwrap().rgb = Bytes::from_static(b"abc"),
            "transition.state.rgb",
        );
        check(&|t| t.next_state = None, "transition.next_state");
        check(
            &|t| t.action.as_mut().unwrap().rotation = 19,
            "transition.action.rotation",
        );
        check(&|t| t.action.as_mut().unwrap().row = 8, "transition.action");
        check(
            &|t| t.state.as_mut().unwrap().height = 9,
            "transition.state.height/width",
        );
        check(
            &|t| {
                let mut d = t.state.as_ref().unwrap().depth_f16.to_vec();
                d[4..6].copy_from_slice(&half::f16::NAN.to_le_bytes());
                t.state.as_mut().unwrap().depth_f16 = Bytes::from(d);
            },
            "transition.state.depth_f16",
        );
        assert_eq!(
            Transition::from_proto("transition", None, &SHAPE)
                .unwrap_err()
                .field,
            "transition"
        );
    }

    proptest::proptest! {
        #[test]
        fn the_first_non_finite_depth_is_found_wherever_it_lies(
            bits in proptest::collection::vec(proptest::prelude::any::<u16>(), 0..400),
            bad in proptest::collection::vec((0usize..400, 0usize..3), 0..4),
        ) {
            // Any finite value (negative, subnormal, the largest) first: clear an exponent
            // bit of the non-finite ones.
            let mut values: Vec<half::f16> = bits
                .iter()
                .map(|&b| half::f16::from_bits(if b & 0x7C00 == 0x7C00 { b & !0x0400 } else { b }))
                .collect();
            let len = values.len();
            for (i, kind) in bad {
                if i < len {
                    values[i] = [half::f16::NAN, half::f16::INFINITY, half::f16::NEG_INFINITY][kind];
                }
            }
            let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
            let expected = values.iter().position(|v| !v.is_finite());
            proptest::prop_assert_eq!(first_non_finite_f16(&bytes), expected);
        }
    }
}
