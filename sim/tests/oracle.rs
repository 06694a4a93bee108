//! A scripted policy with ground truth shows that generated scenes can be solved with the
//! configured rotations, and that decoys cannot be used.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

use fa_ddqn_sim::scene::Footprint;
use fa_ddqn_sim::{Action, Env, ObjectState, Role, SceneGenerator, SimConfig};

/// Yaw of a body from its `[x, y, z, w]` quaternion (objects stay upright).
fn yaw(o: &ObjectState) -> f32 {
    let [x, y, z, w] = o.rotation;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

fn footprint(env: &Env, o: &ObjectState) -> Footprint {
    Footprint::of(
        &env.scene().objects[o.id.index()].shape,
        o.position[0],
        o.position[1],
        yaw(o),
    )
}

/// Pushes the target straight at the nearest point of the chosen pin body, starting just
/// behind the target, with the rotation best aligned to it that the robot does not refuse.
fn oracle_step(env: &mut Env, pin_role: Role) -> Option<fa_ddqn_sim::StepOutcome> {
    let config = env.config().clone();
    let objects = env.objects();
    let target = objects.iter().find(|o| o.role == Role::Target)?;
    let t = footprint(env, target);
    let c = t.center();
    let pin = objects
        .iter()
        .filter(|o| o.present && o.role == pin_role)
        .map(|o| {
            let p = footprint(env, o).closest_point(c);
            (((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt(), p)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))?;
    let wanted = (pin.1[1] - c[1]).atan2(pin.1[0] - c[0]);
    let mut rotations: Vec<f32> = config.rotations.angles_deg();
    let misalignment = |phi_deg: f32| {
        let (ux, uy) = fa_ddqn_sim::push_direction(phi_deg.to_radians());
        -(ux * wanted.cos() + uy * wanted.sin())
    };
    rotations.sort_by(|a, b| misalignment(*a).total_cmp(&misalignment(*b)));
    let g = &config.grasp;
    for phi_deg in rotations.into_iter().take(5) {
        let (ux, uy) = fa_ddqn_sim::push_direction(phi_deg.to_radians());
        let back = t.extent_along([ux, uy]) + g.finger_thickness_m / 2.0 + 0.004;
        let start = [c[0] - ux * back, c[1] - uy * back];
        let action = Action {
            x: start[0] + ux * g.push_distance_m,
            y: start[1] + uy * g.push_distance_m,
            phi: phi_deg.to_radians(),
        };
        if !config.workspace.contains(action.x, action.y) {
            continue;
        }
        let outcome = env.step(action).ok()?;
        if outcome.refused.is_none() || outcome.end.is_some() {
            return Some(outcome);
        }
    }
    None
}

fn success_rate(generator: SceneGenerator, pin_role: Role, episodes: u64) -> f64 {
    let config = SimConfig::default();
    let mut successes = 0;
    for seed in 0..episodes {
        let mut env = Env::generate(&config, generator, 1000 + seed).unwrap();
        while env.end().is_none() {
            match oracle_step(&mut env, pin_role) {
                Some(outcome) if outcome.grasp_success => successes += 1,
                Some(_) => {}
                None => break,
            }
        }
    }
    successes as f64 / episodes as f64
}

#[test]
fn pushing_the_target_at_its_fixture_usually_succeeds_within_k_steps() {
    for generator in [
        SceneGenerator::Phase1,
        SceneGenerator::Phase2,
        SceneGenerator::Phase3,
        SceneGenerator::NovelFixture,
        SceneGenerator::NovelTarget,
    ] {
        let rate = success_rate(generator, Role::Fixture, 100);
        println!("{generator}: oracle success {:.0} %", rate * 100.0);
        assert!(
            rate >= 0.7,
            "{generator}: oracle success only {:.0} %",
            rate * 100.0
        );
    }
}

#[test]
fn pushing_the_target_at_the_decoy_almost_never_succeeds() {
    let rate = success_rate(SceneGenerator::Phase3, Role::Decoy, 100);
    println!("phase3 pushing at the decoy: success {:.0} %", rate * 100.0);
    // The decoy slides; only an accidental pin against the real fixture could succeed.
    assert!(
        rate <= 0.1,
        "pushing at the decoy succeeded {:.0} %",
        rate * 100.0
    );
}
