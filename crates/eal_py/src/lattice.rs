//! `Lattice`, `Plan` and `plan`.

use eal_core::lattice::{Action, Lattice as CoreLattice};
use eal_core::planner::{self, Candidates};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyString;

use crate::convert;
use crate::error::{input_error, run_detached, to_py};

type StateTuple = (usize, usize, usize, usize);

/// The state lattice of a house: cells `(i, j)` of a bool `(H, W)` reachable mask, `n_yaw`
/// headings (4 or 8; yaw 0 faces +i, clockwise) and `n_pitch` pitches (0 looks highest).
/// States are numbered in C order over `(H, W, n_yaw, n_pitch)`; actions 0-7 are MoveAhead,
/// MoveBack, MoveLeft, MoveRight, RotateLeft, RotateRight, LookUp, LookDown
/// (docs/design.md §2).
#[pyclass(module = "eal._eal", frozen)]
pub struct Lattice {
    pub inner: CoreLattice,
}

impl Lattice {
    fn tuple(&self, index: usize) -> StateTuple {
        let s = self.inner.state(index);
        (s.i, s.j, s.yaw, s.pitch)
    }

    /// A state argument: a flat index or a 4-tuple `(i, j, yaw, pitch)`.
    fn state_arg(&self, obj: &Bound<'_, PyAny>, argument: &str) -> PyResult<usize> {
        let py = obj.py();
        let named = |e: eal_core::EalError| to_py(py, prefix(e, argument));
        if obj.is_instance_of::<pyo3::types::PyBool>() {
            return Err(convert::refused(
                py,
                obj,
                argument,
                "a flat index or a 4-tuple (i, j, yaw, pitch)",
            ));
        }
        if let Ok(flat) = obj.extract::<i64>() {
            return self.inner.checked_flat(flat).map_err(named);
        }
        match obj.extract::<[i64; 4]>() {
            Ok(coords) => self.inner.checked_index(coords).map_err(named),
            Err(_) => Err(convert::refused(
                py,
                obj,
                argument,
                "a flat index or a 4-tuple (i, j, yaw, pitch)",
            )),
        }
    }
}

fn prefix(err: eal_core::EalError, argument: &str) -> eal_core::EalError {
    match err {
        eal_core::EalError::InvalidInput { message, .. } => {
            eal_core::EalError::invalid(argument, message)
        }
        other => other,
    }
}

#[pymethods]
impl Lattice {
    #[new]
    #[pyo3(signature = (reachable, n_yaw = None, n_pitch = None), text_signature = "(reachable, n_yaw=8, n_pitch=4)")]
    fn new(
        py: Python<'_>,
        reachable: &Bound<'_, PyAny>,
        n_yaw: Option<&Bound<'_, PyAny>>,
        n_pitch: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let mask = convert::array::<bool>(reachable, "reachable", Some(&[None, None]))?;
        let (h, w) = (mask.shape()[0], mask.shape()[1]);
        let n_yaw = match n_yaw {
            Some(v) => convert::count(py, v, "n_yaw")?,
            None => 8,
        };
        let n_pitch = match n_pitch {
            Some(v) => convert::count(py, v, "n_pitch")?,
            None => 4,
        };
        let inner = CoreLattice::new(convert::slice(&mask).to_vec(), h, w, n_yaw, n_pitch)
            .map_err(|e| to_py(py, e))?;
        Ok(Lattice { inner })
    }

    /// `(H, W, n_yaw, n_pitch)`.
    #[getter]
    fn shape(&self) -> StateTuple {
        let l = &self.inner;
        (l.height(), l.width(), l.n_yaw(), l.n_pitch())
    }
    #[getter]
    fn height(&self) -> usize {
        self.inner.height()
    }
    #[getter]
    fn width(&self) -> usize {
        self.inner.width()
    }
    #[getter]
    fn n_yaw(&self) -> usize {
        self.inner.n_yaw()
    }
    #[getter]
    fn n_pitch(&self) -> usize {
        self.inner.n_pitch()
    }
    #[getter]
    fn n_states(&self) -> usize {
        self.inner.n_states()
    }
    /// A copy of the `(H, W)` reachable mask.
    #[getter]
    fn reachable<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let flat = PyArray1::from_slice(py, self.inner.reachable_mask());
        flat.reshape([self.inner.height(), self.inner.width()])
            .map(|a| a.into_any())
    }

    fn index(&self, state: &Bound<'_, PyAny>) -> PyResult<usize> {
        self.state_arg(state, "state")
    }

    fn state(&self, index: &Bound<'_, PyAny>) -> PyResult<StateTuple> {
        Ok(self.tuple(self.state_arg(index, "index")?))
    }

    fn is_reachable(&self, state: &Bound<'_, PyAny>) -> PyResult<bool> {
        Ok(self.inner.state_reachable(self.state_arg(state, "state")?))
    }

    fn transitions(&self, state: &Bound<'_, PyAny>) -> PyResult<Vec<(u8, usize)>> {
        let s = self.state_arg(state, "state")?;
        Ok(self
            .inner
            .transitions(s)
            .map(|(a, n)| (a.id(), n))
            .collect())
    }

    fn step(
        &self,
        py: Python<'_>,
        state: &Bound<'_, PyAny>,
        action: &Bound<'_, PyAny>,
    ) -> PyResult<usize> {
        let s = self.state_arg(state, "state")?;
        let action = convert::integer(py, action, "action")?;
        let a = Action::from_id(action).map_err(|e| to_py(py, e))?;
        Ok(self.inner.step(s, a).unwrap_or(s))
    }

    fn distances<'py>(
        &self,
        py: Python<'py>,
        start: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let s = self.state_arg(start, "start")?;
        let (dist, _) = run_detached(py, || Ok(self.inner.breadth_first(s)))?;
        Ok(PyArray1::from_vec(
            py,
            dist.into_iter().map(i64::from).collect(),
        ))
    }

    fn shortest_path(
        &self,
        py: Python<'_>,
        start: &Bound<'_, PyAny>,
        goal: &Bound<'_, PyAny>,
    ) -> PyResult<Vec<u32>> {
        let s = self.state_arg(start, "start")?;
        let g = self.state_arg(goal, "goal")?;
        match run_detached(py, || Ok(self.inner.shortest_path(s, g)))? {
            Some(actions) => Ok(actions.into_iter().map(u32::from).collect()),
            None => Err(to_py(
                py,
                eal_core::EalError::Planning(format!(
                    "state {:?} cannot be reached from {:?}",
                    self.tuple(g),
                    self.tuple(s)
                )),
            )),
        }
    }

    fn reachable_states<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        let states: Vec<i64> = self
            .inner
            .reachable_states()
            .into_iter()
            .map(|s| s as i64)
            .collect();
        PyArray1::from_vec(py, states)
    }

    fn states_of<'py>(
        &self,
        py: Python<'py>,
        indices: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let view = convert::array::<i64>(indices, "indices", Some(&[None]))?;
        let mut out = Vec::with_capacity(view.len() * 4);
        for &flat in convert::slice(&view) {
            let s = self
                .inner
                .checked_flat(flat)
                .map_err(|e| to_py(py, prefix(e, "indices")))?;
            let (i, j, y, p) = self.tuple(s);
            out.extend([i as i64, j as i64, y as i64, p as i64]);
        }
        PyArray1::from_vec(py, out).reshape([view.len(), 4])
    }

    fn indices_of<'py>(
        &self,
        py: Python<'py>,
        states: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let view = convert::array::<i64>(states, "states", Some(&[None, Some(4)]))?;
        let data = convert::slice(&view);
        let out = data
            .chunks_exact(4)
            .map(|c| {
                self.inner
                    .checked_index([c[0], c[1], c[2], c[3]])
                    .map(|s| s as i64)
                    .map_err(|e| to_py(py, prefix(e, "states")))
            })
            .collect::<PyResult<Vec<i64>>>()?;
        Ok(PyArray1::from_vec(py, out))
    }

    fn __repr__(&self) -> String {
        let l = &self.inner;
        let reachable = l.reachable_mask().iter().filter(|r| **r).count();
        format!(
            "Lattice(H={}, W={}, n_yaw={}, n_pitch={}, reachable_cells={reachable})",
            l.height(),
            l.width(),
            l.n_yaw(),
            l.n_pitch()
        )
    }
}

/// The answer of `eal.plan`: `destination` `(i, j, yaw, pitch)`, `path` (states, the start
/// excluded), `actions` (one per path state), `alpha` (float64 `(K,)` mean UCB of each
/// candidate's path, `-inf` when unreachable), `candidates` (int `(K, 4)`) and `cost`.
#[pyclass(module = "eal._eal", frozen)]
pub struct Plan {
    destination: StateTuple,
    destination_index: usize,
    path: Vec<StateTuple>,
    path_indices: Vec<usize>,
    actions: Vec<u32>,
    alpha: Vec<f64>,
    candidates: Vec<StateTuple>,
    cost: f64,
}

#[pymethods]
impl Plan {
    #[getter]
    fn destination(&self) -> StateTuple {
        self.destination
    }
    #[getter]
    fn destination_index(&self) -> usize {
        self.destination_index
    }
    #[getter]
    fn path(&self) -> Vec<StateTuple> {
        self.path.clone()
    }
    #[getter]
    fn path_indices(&self) -> Vec<usize> {
        self.path_indices.clone()
    }
    #[getter]
    fn actions(&self) -> Vec<u32> {
        self.actions.clone()
    }
    #[getter]
    fn alpha<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.alpha)
    }
    #[getter]
    fn candidates<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let flat: Vec<i64> = self
            .candidates
            .iter()
            .flat_map(|&(i, j, y, p)| [i as i64, j as i64, y as i64, p as i64])
            .collect();
        PyArray1::from_vec(py, flat).reshape([self.candidates.len(), 4])
    }
    #[getter]
    fn cost(&self) -> f64 {
        self.cost
    }
    fn __len__(&self) -> usize {
        self.path.len()
    }
    fn __repr__(&self) -> String {
        format!(
            "Plan(destination={:?}, steps={}, cost={:.4}, candidates={})",
            self.destination,
            self.path.len(),
            self.cost,
            self.candidates.len()
        )
    }
}

/// The Adaptive agent's next destination and the path to it (docs/design.md §2).
///
/// `ucb`: float64 `(H, W, n_yaw, n_pitch)`, finite on reachable states; `visited`: bool
/// `(H, W)`; `start`: a reachable state (flat index or `(i, j, yaw, pitch)`); `candidates`:
/// an int (drawn with `seed`), an int `(K, 4)` array of states, or `"all"`. Paths minimise the
/// cost `(1 - u) / 2` of entering each unvisited state (1 for visited cells, `u` the UCB
/// normalised to `[0, 1]`), then steps, then minus the summed UCB; the destination is the
/// candidate whose path has the highest mean UCB. Returns an `eal.Plan`; raises
/// `eal.PlanningError` when no candidate is reachable.
#[pyfunction]
#[pyo3(signature = (lattice, ucb, visited, start, candidates = None, seed = None))]
pub fn plan(
    py: Python<'_>,
    lattice: &Bound<'_, PyAny>,
    ucb: &Bound<'_, PyAny>,
    visited: &Bound<'_, PyAny>,
    start: &Bound<'_, PyAny>,
    candidates: Option<&Bound<'_, PyAny>>,
    seed: Option<&Bound<'_, PyAny>>,
) -> PyResult<Plan> {
    let lattice = lattice
        .cast::<Lattice>()
        .map_err(|_| input_error(py, "lattice: expected an eal.Lattice"))?
        .get();
    let l = &lattice.inner;
    let ucb = convert::array::<f64>(
        ucb,
        "ucb",
        Some(&[
            Some(l.height()),
            Some(l.width()),
            Some(l.n_yaw()),
            Some(l.n_pitch()),
        ]),
    )?;
    let visited = convert::array::<bool>(
        visited,
        "visited",
        Some(&[Some(l.height()), Some(l.width())]),
    )?;
    let start = lattice.state_arg(start, "start")?;
    let seed = convert::seed(py, seed)?;
    let candidates = match candidates {
        None => Candidates::Random { n: 50, seed },
        Some(c) if c.is_none() => Candidates::Random { n: 50, seed },
        Some(c) if c.is_instance_of::<PyString>() => {
            let text: String = c.extract()?;
            if text != "all" {
                return Err(input_error(
                    py,
                    format!(
                        "candidates: expected an int, an array of states or \"all\", got {text:?}"
                    ),
                ));
            }
            Candidates::All
        }
        Some(c) if convert::is_scalar_int(c)? => Candidates::Random {
            n: convert::count(py, c, "candidates")?,
            seed,
        },
        Some(c) => {
            let view = convert::array::<i64>(c, "candidates", Some(&[None, Some(4)]))?;
            let list = convert::slice(&view)
                .chunks_exact(4)
                .map(|s| l.checked_index([s[0], s[1], s[2], s[3]]))
                .collect::<Result<Vec<usize>, _>>()
                .map_err(|e| to_py(py, prefix(e, "candidates")))?;
            Candidates::Given(list)
        }
    };
    let (ucb_slice, visited_slice) = (convert::slice(&ucb), convert::slice(&visited));
    let p = run_detached(py, || {
        planner::plan(l, ucb_slice, visited_slice, start, candidates)
    })?;
    let tuple = |s: usize| lattice.tuple(s);
    Ok(Plan {
        destination: tuple(p.destination),
        destination_index: p.destination,
        path: p.path.iter().map(|&s| tuple(s)).collect(),
        path_indices: p.path,
        actions: p.actions.into_iter().map(u32::from).collect(),
        alpha: p.alpha,
        candidates: p.candidates.iter().map(|&s| tuple(s)).collect(),
        cost: p.cost,
    })
}
