//! Puts the Python library's folder on the test binaries' rpath, so they find the libpython pyo3 linked
//! (a pyenv or venv build is rarely on the loader's default path).
fn main() {
    pyo3_build_config::add_libpython_rpath_link_args();
}
