//! With the `mujoco` feature: an rpath to the MuJoCo library folder for this crate's tests, benches and
//! examples, so that they load `libmujoco.so` without `LD_LIBRARY_PATH` (mujoco-rs's build script only
//! links it). The folder is `MUJOCO_DYNAMIC_LINK_DIR`, which `.cargo/config.toml` points at
//! `third_party/mujoco/lib` (filled by `cargo xtask setup-mujoco`).

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        return;
    }
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
