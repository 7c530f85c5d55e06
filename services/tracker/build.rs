//! Records libmujoco's directory in the simulator's binaries (rpath), so that they start without
//! LD_LIBRARY_PATH: under systemd, the launcher, or a plain shell.
fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
