//! Lets the `fa-ddqn` binary find libtorch at run time without `LD_LIBRARY_PATH`: when
//! `LIBTORCH` is set (scripts/setup.sh writes it to `.deps/env.sh`), embed its `lib`
//! directory as an rpath.

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Ok(libtorch) = std::env::var("LIBTORCH") {
        println!("cargo:rustc-link-arg-bins=-Wl,-rpath,{libtorch}/lib");
        println!("cargo:rustc-link-arg-tests=-Wl,-rpath,{libtorch}/lib");
        println!("cargo:rustc-env=FA_DDQN_LIBTORCH={libtorch}");
    }
}
