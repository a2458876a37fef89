//! `vega-py`: the native half of the `vega_bench` Python package — VEGA-Bench shards, evaluation, the
//! signed ESDF and the MPPI planner, exposed to Python through pyo3 as the extension module
//! `vega_bench._vega_bench`. The pure-Python layer (`python/python/vega_bench/`) wraps it in dataclasses,
//! the PyTorch dataset and the plots.
//!
//! Key design decisions:
//! - **The same Rust functions as the CLI.** Reading is `vega_shard::Bench` (random access through the MCAP
//!   indexes), scoring is `vega_shard::evaluate::evaluate` and its `EvalReport::to_json()` — exactly what
//!   `vega eval --json` prints — so Python and the CLI agree to the last digit by construction.
//! - **No copies where the data allow.** Every array handed to Python is a `Vec` moved into a NumPy array
//!   (`IntoPyArray`), shaped by `ndarray` without another copy; the work (chunk decompression, protobuf,
//!   JPEG decoding, resizing, planning) runs with the GIL released.
//! - **No panics across the FFI boundary.** Every `Result` is mapped to a Python exception; shard errors
//!   become `VegaError` (a subclass of `OSError`) whose message names the file and the reason, with `path`
//!   and `reason` attributes. Handles are not picklable: a process opens its own (see `vega_bench.torch`).
//!
//! pyo3 0.30 has no `extension-module` feature to switch: maturin sets `PYO3_BUILD_EXTENSION_MODULE`
//! when it builds the wheel, and a plain `cargo build` / `cargo test` links libpython normally.

use pyo3::prelude::*;

mod alloc;
mod bench;
mod convert;
mod errors;
mod kernels;
mod pipeline;
mod planar;
pub mod tuples;

pub use errors::VegaError;

/// Rust allocations of the extension (the frames' buffers, handed to numpy and freed by Rust when the
/// arrays go) come from mimalloc, which reuses them; see `Cargo.toml`.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The extension module `vega_bench._vega_bench`.
#[pymodule]
fn _vega_bench(m: &Bound<'_, PyModule>) -> PyResult<()> {
    alloc::configure_allocator();
    let py = m.py();
    m.add("VegaError", py.get_type::<VegaError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("FORMAT_VERSION", vega_shard::FORMAT_VERSION)?;
    m.add_class::<bench::PyBench>()?;
    m.add_class::<bench::PyPipeline>()?;
    m.add_function(wrap_pyfunction!(bench::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(bench::evaluate_jsonl, m)?)?;
    m.add_function(wrap_pyfunction!(bench::read_predictions_jsonl, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::esdf, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::plan, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::mppi_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::straight_line, m)?)?;
    Ok(())
}
