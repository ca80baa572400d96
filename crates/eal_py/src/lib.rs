//! `eal._eal`: the thin PyO3 binding of `eal_core`. Public names are re-exported, documented
//! and typed by the Python package `eal`; this module only converts arguments, releases the
//! GIL around the kernels and maps errors (see `error.rs`).

mod convert;
mod error;
mod forest;
mod kernels;
mod lattice;

use pyo3::prelude::*;

#[pymodule(gil_used = false)]
fn _eal(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<forest::Forest>()?;
    m.add_class::<lattice::Lattice>()?;
    m.add_class::<lattice::Plan>()?;
    m.add_function(wrap_pyfunction!(lattice::plan, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::discrepancy, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::discrepancy_batch, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::ccms, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::kmedoids, m)?)?;
    Ok(())
}
