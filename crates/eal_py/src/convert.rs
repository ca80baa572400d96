//! Argument conversion: every array argument is copied once into a private C-contiguous array
//! of the dtype the kernel reads (kernels run without the GIL, and a borrowed array could be
//! written by another Python thread mid-read); anything else is an `InputError` naming the
//! argument.

use numpy::{Element, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;

use crate::error::input_error;

static NUMPY: PyOnceLock<Py<PyModule>> = PyOnceLock::new();

/// The dtypes the binding reads.
#[derive(Clone, Copy)]
pub enum Kind {
    /// float64; any float dtype is accepted and converted.
    F64,
    /// float32; any float dtype is accepted and converted.
    F32,
    /// int64; any integer dtype is accepted and converted.
    I64,
    /// bool only.
    Bool,
}

impl Kind {
    fn numpy_kinds(self) -> &'static str {
        match self {
            // Integer pixel boxes and integer scores convert exactly enough; bools do not.
            Kind::F64 | Kind::F32 => "fiu",
            Kind::I64 => "iu",
            Kind::Bool => "b",
        }
    }
    fn dtype(self) -> &'static str {
        match self {
            Kind::F64 => "float64",
            Kind::F32 => "float32",
            Kind::I64 => "int64",
            Kind::Bool => "bool",
        }
    }
}

/// An element type the binding reads, with the dtype family it accepts: the dtype follows from
/// the type a kernel reads, so that a call cannot ask for one and read another.
pub trait Readable: Element {
    /// The dtype read and the dtypes accepted for it.
    const KIND: Kind;
}

impl Readable for f64 {
    const KIND: Kind = Kind::F64;
}
impl Readable for f32 {
    const KIND: Kind = Kind::F32;
}
impl Readable for i64 {
    const KIND: Kind = Kind::I64;
}
impl Readable for bool {
    const KIND: Kind = Kind::Bool;
}

/// A C-contiguous read-only view of a private copy of `obj` as `T` (no other reference to it
/// exists, so no Python thread can change it while a kernel reads it without the GIL), with
/// `shape` checked when given (`None` entries accept any length).
pub fn array<'py, T: Readable>(
    obj: &Bound<'py, PyAny>,
    argument: &str,
    shape: Option<&[Option<usize>]>,
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    let kind = T::KIND;
    let py = obj.py();
    let np = NUMPY
        .get_or_try_init(py, || py.import("numpy").map(Bound::unbind))?
        .bind(py);
    let arr = np
        .call_method1("asarray", (obj,))
        .map_err(|e| input_error(py, format!("{argument}: not an array ({e})")))?;
    let dtype = arr.getattr("dtype")?;
    let found_kind: String = dtype.getattr("kind")?.extract()?;
    // An empty list has dtype float64 under numpy.asarray: any empty array is accepted.
    let size: usize = arr.getattr("size")?.extract()?;
    if size > 0 && !kind.numpy_kinds().contains(found_kind.as_str()) {
        return Err(input_error(
            py,
            format!(
                "{argument}: expected dtype {}, got {}",
                kind.dtype(),
                dtype.str()?
            ),
        ));
    }
    let kwargs = pyo3::types::PyDict::new(py);
    kwargs.set_item("dtype", kind.dtype())?;
    kwargs.set_item("order", "C")?;
    kwargs.set_item("copy", true)?;
    let arr = np.getattr("array")?.call((arr,), Some(&kwargs))?;
    let view: PyReadonlyArrayDyn<'py, T> = arr.extract().map_err(|e| {
        input_error(
            py,
            format!("{argument}: cannot be read as {} ({e})", kind.dtype()),
        )
    })?;
    if let Some(expected) = shape {
        let actual = view.shape();
        let fits = actual.len() == expected.len()
            && actual
                .iter()
                .zip(expected)
                .all(|(a, e)| e.is_none_or(|e| e == *a));
        if !fits {
            let want: Vec<String> = expected
                .iter()
                .map(|e| e.map_or("N".to_string(), |v| v.to_string()))
                .collect();
            return Err(input_error(
                py,
                format!(
                    "{argument}: expected shape ({}), got ({})",
                    want.join(", "),
                    actual
                        .iter()
                        .map(|a| a.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
    }
    Ok(view)
}

/// The contiguous data of a view (always contiguous after [`array`]).
pub fn slice<'a, T: Element>(view: &'a PyReadonlyArrayDyn<'_, T>) -> &'a [T] {
    view.as_slice()
        .expect("array() returns C-contiguous arrays")
}

/// The `InputError` for an argument of the wrong kind: "`argument`: expected `what`, got
/// `repr(obj)`".
pub fn refused(py: Python<'_>, obj: &Bound<'_, PyAny>, argument: &str, what: &str) -> PyErr {
    input_error(
        py,
        format!(
            "{argument}: expected {what}, got {}",
            obj.repr().map(|r| r.to_string()).unwrap_or_default()
        ),
    )
}

/// A seed: `None` or an int in `0..2**64`.
pub fn seed(py: Python<'_>, obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<u64>> {
    match obj {
        None => Ok(None),
        Some(o) if o.is_none() => Ok(None),
        Some(o) => o
            .extract::<u64>()
            .map(Some)
            .map_err(|_| refused(py, o, "seed", "None or an int in 0..2**64")),
    }
}

/// An integer argument (a Python or numpy int, not a bool); one outside int64 is an
/// `InputError`, not an `OverflowError`.
pub fn integer(py: Python<'_>, obj: &Bound<'_, PyAny>, argument: &str) -> PyResult<i64> {
    if obj.is_instance_of::<pyo3::types::PyBool>() {
        return Err(input_error(
            py,
            format!("{argument}: expected an int, got a bool"),
        ));
    }
    obj.extract::<i64>()
        .map_err(|_| refused(py, obj, argument, "an int in the int64 range"))
}

/// A non-negative integer argument.
pub fn count(py: Python<'_>, obj: &Bound<'_, PyAny>, argument: &str) -> PyResult<usize> {
    let value = integer(py, obj, argument)?;
    usize::try_from(value).map_err(|_| refused(py, obj, argument, "a non-negative int"))
}

/// A bool argument: Python's `bool` or numpy's `bool_`, nothing else (`"no"`, 0 and 1 are
/// refused, so that a mistyped flag is an error rather than a truthy value).
pub fn flag(py: Python<'_>, obj: &Bound<'_, PyAny>, argument: &str) -> PyResult<bool> {
    let numpy_bool = obj
        .get_type()
        .fully_qualified_name()
        .map(|n| {
            let name = n.to_string();
            name == "numpy.bool" || name == "numpy.bool_"
        })
        .unwrap_or(false);
    let is_bool = obj.is_instance_of::<pyo3::types::PyBool>() || numpy_bool;
    if !is_bool {
        return Err(refused(py, obj, argument, "a bool"));
    }
    obj.extract::<bool>()
        .map_err(|_| input_error(py, format!("{argument}: expected a bool")))
}

/// A real-number argument (a Python or numpy int or float; not a bool).
pub fn number(py: Python<'_>, obj: &Bound<'_, PyAny>, argument: &str) -> PyResult<f64> {
    let refuse = || refused(py, obj, argument, "a number");
    if obj.is_instance_of::<pyo3::types::PyBool>() {
        return Err(refuse());
    }
    obj.extract::<f64>().map_err(|_| refuse())
}

/// Whether `obj` is a scalar int (Python's, or a 0-d numpy integer), not an array.
pub fn is_scalar_int(obj: &Bound<'_, PyAny>) -> PyResult<bool> {
    if obj.is_instance_of::<pyo3::types::PyBool>() || obj.extract::<i64>().is_err() {
        return Ok(false);
    }
    if !obj.hasattr("ndim")? {
        return Ok(true);
    }
    Ok(obj
        .getattr("ndim")?
        .extract::<usize>()
        .map(|d| d == 0)
        .unwrap_or(false))
}

/// A sequence of non-negative integers (a shape, a list of axes), each checked as [`count`].
pub fn counts(py: Python<'_>, obj: &Bound<'_, PyAny>, argument: &str) -> PyResult<Vec<usize>> {
    let refuse = || refused(py, obj, argument, "a sequence of non-negative ints");
    if obj.is_instance_of::<pyo3::types::PyString>() {
        return Err(refuse());
    }
    let items = obj.try_iter().map_err(|_| refuse())?;
    items
        .enumerate()
        .map(|(k, item)| {
            let item = item.map_err(|_| refuse())?;
            count(py, &item, &format!("{argument}[{k}]"))
        })
        .collect()
}
