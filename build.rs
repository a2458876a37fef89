//! With the `python-source` feature the `vega` binary embeds CPython: put the folder of the libpython that
//! pyo3 linked on the binary's rpath, so a pyenv/venv interpreter is found at run time rather than another
//! libpython of the same version on the loader's default path (a dependency's link flags never reach the
//! final binary, so `workers/pyhost/build.rs` alone is not enough).
fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if std::env::var_os("CARGO_FEATURE_PYTHON_SOURCE").is_some() {
        pyo3_build_config::add_libpython_rpath_link_args();
    }
}
