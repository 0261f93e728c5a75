//! With the `sdp` feature, links the system's OpenBLAS, which provides the BLAS and LAPACK
//! routines that clarabel's `sdp` feature declares (Debian's `libopenblas-dev` installs it as
//! `libopenblas.so`, LAPACK included; the library itself needs libgfortran). Without the
//! feature nothing is linked, so no daemon ever links a BLAS.

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if std::env::var_os("CARGO_FEATURE_SDP").is_some() {
        println!("cargo:rustc-link-lib=dylib=openblas");
    }
}
