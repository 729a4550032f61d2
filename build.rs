//! Compiles the `extern "C"` ALE shim and links ALE, when the `atari` feature is on.
//!
//! ALE itself is prepared by `scripts/setup-ale.sh` (from the ale-py source package on PyPI)
//! into `$DELAYRL_ALE_DIR`, by default `~/.cache/delayrl/ale-0.12.1`.

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if std::env::var_os("CARGO_FEATURE_ATARI").is_some() {
        #[cfg(feature = "atari")]
        atari::build();
    }
}

#[cfg(feature = "atari")]
mod atari {
    use std::path::PathBuf;

    pub fn build() {
        println!("cargo:rerun-if-env-changed=DELAYRL_ALE_DIR");
        println!("cargo:rerun-if-changed=csrc/ale_shim.cpp");
        let dir = match std::env::var_os("DELAYRL_ALE_DIR") {
            Some(d) => PathBuf::from(d),
            None => {
                let home = std::env::var_os("HOME").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("/root"));
                home.join(".cache/delayrl/ale-0.12.1")
            }
        };
        let stamp = dir.join(".complete");
        println!("cargo:rerun-if-changed={}", stamp.display());
        if !stamp.exists() {
            panic!(
                "the `atari` feature needs ALE, not found in {}: run `bash scripts/setup-ale.sh` first \
                 (or set DELAYRL_ALE_DIR to where it put ALE)",
                dir.display()
            );
        }
        let lib = ["lib", "lib64"].iter().map(|l| dir.join(l)).find(|p| p.join("libale.a").exists());
        let Some(lib) = lib else { panic!("{} holds no libale.a: rerun scripts/setup-ale.sh", dir.display()) };
        cc::Build::new()
            .cpp(true)
            .std("c++17")
            .opt_level(3)
            .include(dir.join("include"))
            .file("csrc/ale_shim.cpp")
            .warnings(false)
            .compile("delayrl_ale_shim");
        println!("cargo:rustc-link-search=native={}", lib.display());
        println!("cargo:rustc-link-lib=static=ale");
        println!("cargo:rustc-link-lib=dylib=z");
        println!("cargo:rustc-link-lib=dylib=stdc++");
        println!("cargo:rustc-env=DELAYRL_ALE_ROMS={}", dir.join("roms").display());
    }
}
