//! What the perception examples share.

use fa_ddqn_sim::{Action, Env, SimError, StepOutcome};
use rand::Rng;

/// One random push through a random object still present: a random rotation of `angles_deg`,
/// the push ending up to 4 cm beyond the object's centre. The object is chosen with ground
/// truth: this is for measurement tools, not a policy. `None` once no object is left or the
/// episode has ended.
pub fn random_push(
    env: &mut Env,
    rng: &mut impl Rng,
    angles_deg: &[f32],
) -> Result<Option<StepOutcome>, SimError> {
    let present: Vec<_> = env.objects().into_iter().filter(|o| o.present).collect();
    if present.is_empty() || env.end().is_some() {
        return Ok(None);
    }
    let object = &present[rng.random_range(0..present.len())];
    let phi = angles_deg[rng.random_range(0..angles_deg.len())].to_radians();
    let reach = rng.random_range(0.0..0.04);
    let (ux, uy) = (-phi.sin(), phi.cos());
    let x = (object.position[0] + ux * reach).clamp(-0.22, 0.22);
    let y = (object.position[1] + uy * reach).clamp(-0.22, 0.22);
    env.step(Action { x, y, phi }).map(Some)
}
