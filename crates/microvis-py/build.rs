// Records the cargo profile so that benchmarks can refuse a debug build.
fn main() {
    let profile = std::env::var("PROFILE").unwrap_or_else(|_| "unknown".into());
    println!("cargo:rustc-env=MICROVIS_PROFILE={profile}");
}
