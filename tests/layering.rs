//! The arrows of the workspace at the Cargo level: what each crate's opening doc says it
//! must not depend on, checked against the resolved dependency graph (`cargo metadata`,
//! normal dependencies, transitively; dev- and build-dependencies do not count).

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// Packages whose presence means "torch", "gRPC", "an async runtime", "shared memory" and
/// "the simulator's physics".
const TORCH: &[&str] = &["tch", "torch-sys"];
const GRPC: &[&str] = &["tonic", "prost"];
const ASYNC: &[&str] = &["tokio"];
const SHM: &[&str] = &["iceoryx2"];
const PHYSICS: &[&str] = &["rapier3d"];

fn forbidden(krate: &str) -> Vec<&'static str> {
    let groups: &[&[&str]] = match krate {
        "fa-ddqn-check" => &[TORCH, GRPC, ASYNC, SHM, PHYSICS],
        "fa-ddqn-sim" => &[TORCH, GRPC, ASYNC, SHM],
        "fa-ddqn-experience" => &[TORCH, GRPC, ASYNC, SHM, PHYSICS],
        "fa-ddqn-proto" => &[],
        "fa-ddqn-perception" => &[TORCH, GRPC, ASYNC, SHM],
        "fa-ddqn-models" => &[GRPC, ASYNC, SHM, PHYSICS],
        "fa-ddqn-actor" => &[GRPC, ASYNC, SHM],
        "fa-ddqn-learner" => &[GRPC, ASYNC, SHM, PHYSICS],
        "fa-ddqn-replay" => &[TORCH, PHYSICS],
        "fa-ddqn-training" | "fa-ddqn-runtime" | "fa-ddqn" => &[],
        other => panic!("a workspace crate this test does not know: {other} (add its rule)"),
    };
    let ours: &[&str] = match krate {
        // The bottom of the workspace: every crate may use it, it uses none of them.
        "fa-ddqn-check" => &[
            "fa-ddqn-check",
            "fa-ddqn-sim",
            "fa-ddqn-experience",
            "fa-ddqn-proto",
            "fa-ddqn-perception",
            "fa-ddqn-models",
            "fa-ddqn-actor",
            "fa-ddqn-learner",
            "fa-ddqn-replay",
            "fa-ddqn-training",
            "fa-ddqn-runtime",
            "fa-ddqn",
        ],
        "fa-ddqn-sim" | "fa-ddqn-experience" | "fa-ddqn-proto" => &[
            "fa-ddqn-sim",
            "fa-ddqn-experience",
            "fa-ddqn-proto",
            "fa-ddqn-perception",
            "fa-ddqn-models",
            "fa-ddqn-actor",
            "fa-ddqn-learner",
            "fa-ddqn-replay",
            "fa-ddqn-training",
            "fa-ddqn-runtime",
            "fa-ddqn",
        ],
        "fa-ddqn-models" => &[
            "fa-ddqn-sim",
            "fa-ddqn-replay",
            "fa-ddqn-actor",
            "fa-ddqn-learner",
        ],
        "fa-ddqn-actor" => &["fa-ddqn-learner", "fa-ddqn-replay", "fa-ddqn-training"],
        "fa-ddqn-learner" => &[
            "fa-ddqn-sim",
            "fa-ddqn-perception",
            "fa-ddqn-replay",
            "fa-ddqn-actor",
            "fa-ddqn-training",
        ],
        "fa-ddqn-replay" => &[
            "fa-ddqn-sim",
            "fa-ddqn-models",
            "fa-ddqn-actor",
            "fa-ddqn-learner",
        ],
        "fa-ddqn-perception" => &["fa-ddqn-models", "fa-ddqn-replay", "fa-ddqn-actor"],
        "fa-ddqn-training" => &["fa-ddqn-runtime", "fa-ddqn"],
        "fa-ddqn-runtime" => &["fa-ddqn"],
        _ => &[],
    };
    groups
        .iter()
        .flat_map(|g| g.iter().copied())
        .chain(ours.iter().copied())
        .collect()
}

/// `cargo metadata` of the workspace, for this machine's platform.
fn metadata() -> serde_json::Value {
    // This machine's packages only (another platform's would have to be downloaded).
    let rustc = Command::new("rustc")
        .arg("-vV")
        .output()
        .expect("rustc -vV runs");
    let rustc = String::from_utf8_lossy(&rustc.stdout);
    let host = rustc
        .lines()
        .find_map(|l| l.strip_prefix("host: "))
        .expect("rustc -vV names the host");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--locked", "--offline"])
        .args(["--filter-platform", host])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("metadata is JSON")
}

/// Every workspace crate with the names of all packages it links (normal dependencies,
/// transitively).
fn closures(meta: &serde_json::Value) -> BTreeMap<String, BTreeSet<String>> {
    let name_of: BTreeMap<&str, &str> = meta["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .map(|p| {
            (
                p["id"].as_str().expect("id"),
                p["name"].as_str().expect("name"),
            )
        })
        .collect();
    let normal: BTreeMap<&str, Vec<&str>> = meta["resolve"]["nodes"]
        .as_array()
        .expect("resolve.nodes")
        .iter()
        .map(|node| {
            let deps = node["deps"]
                .as_array()
                .expect("deps")
                .iter()
                .filter(|d| {
                    d["dep_kinds"]
                        .as_array()
                        .expect("dep_kinds")
                        .iter()
                        .any(|k| k["kind"].is_null())
                })
                .map(|d| d["pkg"].as_str().expect("pkg"))
                .collect();
            (node["id"].as_str().expect("id"), deps)
        })
        .collect();
    meta["workspace_members"]
        .as_array()
        .expect("workspace_members")
        .iter()
        .map(|member| {
            let root = member.as_str().expect("member id");
            let mut seen = BTreeSet::new();
            let mut todo = normal[root].clone();
            while let Some(id) = todo.pop() {
                if seen.insert(id) {
                    todo.extend(normal[id].iter().copied());
                }
            }
            let names = seen.into_iter().map(|id| name_of[id].to_string()).collect();
            (name_of[root].to_string(), names)
        })
        .collect()
}

#[test]
fn each_crate_depends_only_on_what_its_opening_doc_allows() {
    let closures = closures(&metadata());
    assert!(
        closures.len() >= 12,
        "workspace members: {:?}",
        closures.keys()
    );
    let mut broken = Vec::new();
    for (krate, links) in &closures {
        for bad in forbidden(krate) {
            if links.contains(bad) {
                broken.push(format!("{krate} links {bad}"));
            }
        }
    }
    assert!(broken.is_empty(), "layering broken:\n{}", broken.join("\n"));
    // The check can fail: the binary links everything the rules keep out below it.
    for package in [
        "tch",
        "tonic",
        "tokio",
        "iceoryx2",
        "rapier3d",
        "fa-ddqn-runtime",
    ] {
        assert!(
            closures["fa-ddqn"].contains(package),
            "fa-ddqn should link {package}"
        );
    }
}

/// House style: libraries return `thiserror` types that name what is wrong; only the binary
/// uses `anyhow` (to add what it was doing).
#[test]
fn only_the_binary_depends_on_anyhow() {
    let meta = metadata();
    let members: BTreeSet<&str> = meta["workspace_members"]
        .as_array()
        .expect("workspace_members")
        .iter()
        .map(|m| m.as_str().expect("member id"))
        .collect();
    let users: Vec<&str> = meta["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .filter(|p| members.contains(p["id"].as_str().expect("id")))
        .filter(|p| {
            p["dependencies"]
                .as_array()
                .expect("dependencies")
                .iter()
                .any(|d| d["name"] == "anyhow" && d["kind"].is_null())
        })
        .map(|p| p["name"].as_str().expect("name"))
        .collect();
    assert_eq!(
        users,
        ["fa-ddqn"],
        "crates with anyhow as a normal dependency"
    );
}
