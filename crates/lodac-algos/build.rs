//! An rpath to the MuJoCo library folder for this crate's tests and benches. They link `lodac-envs`,
//! which links `libmujoco.so` when the workspace is built with feature `mujoco` (cargo unifies features,
//! so this crate cannot tell); an rpath to a folder that is absent or unused is harmless. The folder is
//! `MUJOCO_DYNAMIC_LINK_DIR`, which `.cargo/config.toml` points at `third_party/mujoco/lib` (filled by
//! `cargo xtask setup-mujoco`). Every crate whose test binaries link `lodac-envs` needs this.

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
