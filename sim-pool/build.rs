// mujoco-rs links libmujoco.so but sets no rpath: give this crate's binaries
// (and test binaries) one, so they run with no environment variables set.
fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    match std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        Ok(dir) => println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}"),
        Err(_) => println!("cargo:warning=MUJOCO_DYNAMIC_LINK_DIR is not set: run launch/setup.sh"),
    }
}
