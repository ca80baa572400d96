//! `Forest`: the histogram random-forest regressor.

use eal_core::forest::{Forest as CoreForest, ForestParams, GridFeature, MeanStd};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::convert;
use crate::error::{input_error, run_detached};

/// The most axes `predict_grid` returns (numpy 1.x allows 32 dimensions).
const MAX_GRID_AXES: usize = 32;

type MeanStdArrays<'py> = (Bound<'py, PyAny>, Bound<'py, PyAny>);

fn arrays<'py>(py: Python<'py>, out: MeanStd, shape: &[usize]) -> PyResult<MeanStdArrays<'py>> {
    Ok((
        PyArray1::from_vec(py, out.mean).reshape(shape)?.into_any(),
        PyArray1::from_vec(py, out.std).reshape(shape)?.into_any(),
    ))
}

fn optional_count(
    py: Python<'_>,
    obj: Option<&Bound<'_, PyAny>>,
    argument: &str,
) -> PyResult<Option<usize>> {
    match obj {
        None => Ok(None),
        Some(o) if o.is_none() => Ok(None),
        Some(o) => convert::count(py, o, argument).map(Some),
    }
}

/// A histogram random-forest regressor with scikit-learn's hyper-parameter meanings and
/// defaults (the Adaptive agent's surrogate). `Forest.fit(x, y, ...)` on float64 `(N, D)` and
/// `(N,)`; `predict(x)` gives the mean and standard deviation over the trees; `predict_grid`
/// evaluates a whole lattice of features at once.
#[pyclass(module = "eal._eal", frozen)]
pub struct Forest {
    inner: CoreForest,
}

#[pymethods]
impl Forest {
    #[staticmethod]
    #[pyo3(signature = (x, y, *, n_trees = None, max_features = None, min_samples_split = None,
                        min_samples_leaf = None, max_depth = None, bootstrap = None,
                        max_bins = None, seed = None, threads = None),
           text_signature = "(x, y, *, n_trees=None, max_features=None, min_samples_split=None, min_samples_leaf=None, max_depth=None, bootstrap=True, max_bins=None, seed=None, threads=None)")]
    #[allow(clippy::too_many_arguments)]
    fn fit(
        py: Python<'_>,
        x: &Bound<'_, PyAny>,
        y: &Bound<'_, PyAny>,
        n_trees: Option<&Bound<'_, PyAny>>,
        max_features: Option<&Bound<'_, PyAny>>,
        min_samples_split: Option<&Bound<'_, PyAny>>,
        min_samples_leaf: Option<&Bound<'_, PyAny>>,
        max_depth: Option<&Bound<'_, PyAny>>,
        bootstrap: Option<&Bound<'_, PyAny>>,
        max_bins: Option<&Bound<'_, PyAny>>,
        seed: Option<&Bound<'_, PyAny>>,
        threads: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let x = convert::array::<f64>(x, "x", Some(&[None, None]))?;
        let n = x.shape()[0];
        let y = convert::array::<f64>(y, "y", Some(&[Some(n)]))?;
        let defaults = ForestParams::default();
        let params = ForestParams {
            n_trees: optional_count(py, n_trees, "n_trees")?.unwrap_or(defaults.n_trees),
            max_features: optional_count(py, max_features, "max_features")?,
            min_samples_split: optional_count(py, min_samples_split, "min_samples_split")?
                .unwrap_or(defaults.min_samples_split),
            min_samples_leaf: optional_count(py, min_samples_leaf, "min_samples_leaf")?
                .unwrap_or(defaults.min_samples_leaf),
            max_depth: optional_count(py, max_depth, "max_depth")?,
            bootstrap: bootstrap.map_or(Ok(true), |b| convert::flag(py, b, "bootstrap"))?,
            max_bins: optional_count(py, max_bins, "max_bins")?.unwrap_or(defaults.max_bins),
            seed: convert::seed(py, seed)?,
            threads: optional_count(py, threads, "threads")?.unwrap_or(defaults.threads),
        };
        let d = x.shape()[1];
        let (xs, ys) = (convert::slice(&x), convert::slice(&y));
        let inner = run_detached(py, || CoreForest::fit(xs, d, ys, &params))?;
        Ok(Forest { inner })
    }

    #[getter]
    fn n_trees(&self) -> usize {
        self.inner.n_trees()
    }

    #[getter]
    fn n_features(&self) -> usize {
        self.inner.n_features()
    }

    #[getter]
    fn n_leaves(&self) -> usize {
        self.inner.n_leaves()
    }

    #[getter]
    fn depth(&self) -> usize {
        self.inner.depth()
    }

    fn predict<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<MeanStdArrays<'py>> {
        let x = self.rows(x)?;
        let m = x.shape()[0];
        let xs = convert::slice(&x);
        let out = run_detached(py, || self.inner.predict(xs))?;
        arrays(py, out, &[m])
    }

    fn predict_trees<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let x = self.rows(x)?;
        let m = x.shape()[0];
        let xs = convert::slice(&x);
        let out = run_detached(py, || self.inner.predict_trees(xs))?;
        Ok(PyArray1::from_vec(py, out)
            .reshape([self.inner.n_trees(), m])?
            .into_any())
    }

    fn predict_grid<'py>(
        &self,
        py: Python<'py>,
        shape: &Bound<'py, PyAny>,
        axes: &Bound<'py, PyAny>,
        values: Vec<Bound<'py, PyAny>>,
    ) -> PyResult<MeanStdArrays<'py>> {
        let shape = convert::counts(py, shape, "shape")?;
        if shape.len() > MAX_GRID_AXES {
            // numpy refuses arrays of more dimensions (32 before numpy 2, 64 since).
            return Err(input_error(
                py,
                format!("shape: at most {MAX_GRID_AXES} axes, got {}", shape.len()),
            ));
        }
        let axes = convert::counts(py, axes, "axes")?;
        if axes.len() != values.len() {
            return Err(input_error(
                py,
                format!(
                    "axes and values: one axis per feature, got {} axes and {} value arrays",
                    axes.len(),
                    values.len()
                ),
            ));
        }
        let views = values
            .iter()
            .enumerate()
            .map(|(f, v)| convert::array::<f64>(v, &format!("values[{f}]"), Some(&[None])))
            .collect::<PyResult<Vec<_>>>()?;
        let mut features = Vec::with_capacity(axes.len());
        for (&axis, view) in axes.iter().zip(&views) {
            features.push(GridFeature {
                axis,
                values: convert::slice(view),
            });
        }
        let out = run_detached(py, || self.inner.predict_grid(&shape, &features))?;
        arrays(py, out, &shape)
    }

    fn __repr__(&self) -> String {
        format!(
            "Forest(n_trees={}, n_features={}, n_leaves={}, depth={})",
            self.inner.n_trees(),
            self.inner.n_features(),
            self.inner.n_leaves(),
            self.inner.depth()
        )
    }
}

impl Forest {
    fn rows<'py>(&self, x: &Bound<'py, PyAny>) -> PyResult<numpy::PyReadonlyArrayDyn<'py, f64>> {
        convert::array::<f64>(x, "x", Some(&[None, Some(self.inner.n_features())]))
    }
}
