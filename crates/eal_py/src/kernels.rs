//! `discrepancy`, `discrepancy_batch`, `ccms`, `kmedoids`.

use eal_core::ccms::{self as core_ccms, Objects};
use eal_core::discrepancy::{self as core_disc, Buffer, Detections, Ignore, Rect};
use eal_core::kmedoids as core_kmedoids;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::convert;
use crate::error::{input_error, run_detached};

/// Two numpy arrays returned together.
type ArrayPair<'py, A, B> = (Bound<'py, PyArray1<A>>, Bound<'py, PyArray1<B>>);

fn rects(data: &[f64]) -> &[Rect] {
    // A view of the flat (N, 4) data as N rectangles, without copying.
    let (chunks, rest) = data.as_chunks::<4>();
    debug_assert!(rest.is_empty());
    chunks
}

/// Boxes and their classes, as every discrepancy kernel reads them: float `(N, 4)` pixel boxes
/// and int `(N,)` classes (the lengths are checked by the core against each other).
type BoxArrays<'py> = (PyReadonlyArrayDyn<'py, f64>, PyReadonlyArrayDyn<'py, i64>);

fn boxes_arg<'py>(
    boxes: &Bound<'py, PyAny>,
    classes: &Bound<'py, PyAny>,
    [boxes_name, classes_name]: [&str; 2],
) -> PyResult<BoxArrays<'py>> {
    Ok((
        convert::array::<f64>(boxes, boxes_name, Some(&[None, Some(4)]))?,
        convert::array::<i64>(classes, classes_name, Some(&[None]))?,
    ))
}

fn detections<'a>((boxes, classes): &'a BoxArrays<'_>) -> Detections<'a> {
    Detections {
        boxes: rects(convert::slice(boxes)),
        classes: convert::slice(classes),
    }
}

fn rect_arg(obj: &Bound<'_, PyAny>, argument: &str) -> PyResult<Rect> {
    let view = convert::array::<f64>(obj, argument, Some(&[Some(4)]))?;
    let s = convert::slice(&view);
    Ok([s[0], s[1], s[2], s[3]])
}

/// An optional number argument, `default` when not given.
fn optional_number(
    py: Python<'_>,
    obj: Option<&Bound<'_, PyAny>>,
    argument: &str,
    default: f64,
) -> PyResult<f64> {
    obj.map_or(Ok(default), |v| convert::number(py, v, argument))
}

fn ignore_arg(
    py: Python<'_>,
    min_size: Option<&Bound<'_, PyAny>>,
    border: Option<&Bound<'_, PyAny>>,
) -> PyResult<Ignore> {
    let ignore = Ignore {
        min_size: optional_number(py, min_size, "min_size", 24.0)?,
        border: optional_number(py, border, "border", 16.0)?,
    };
    ignore.validate().map_err(|e| crate::error::to_py(py, e))?;
    Ok(ignore)
}

/// Prediction Discrepancy of one pair of overlapping frames (docs/design.md §3).
///
/// `boxes_a`, `boxes_b`: float `(N, 4)` pixel boxes `x0, y0, x1, y1`; `classes_a`,
/// `classes_b`: int `(N,)`; `region_a`, `region_b`: the overlap rectangle `(x0, y0, x1, y1)`
/// in each frame's pixels. A box counts when its centre lies in its region; boxes smaller than
/// `min_size` or within `border` pixels of the region's edge may go unmatched. Returns the
/// per-class count difference of the two frames' boxes in the overlap, an int.
#[pyfunction]
#[pyo3(
    signature = (boxes_a, classes_a, boxes_b, classes_b, region_a, region_b, min_size = None, border = None),
    text_signature = "(boxes_a, classes_a, boxes_b, classes_b, region_a, region_b, min_size=24.0, border=16.0)"
)]
#[allow(clippy::too_many_arguments)]
pub fn discrepancy(
    py: Python<'_>,
    boxes_a: &Bound<'_, PyAny>,
    classes_a: &Bound<'_, PyAny>,
    boxes_b: &Bound<'_, PyAny>,
    classes_b: &Bound<'_, PyAny>,
    region_a: &Bound<'_, PyAny>,
    region_b: &Bound<'_, PyAny>,
    min_size: Option<&Bound<'_, PyAny>>,
    border: Option<&Bound<'_, PyAny>>,
) -> PyResult<u32> {
    let frame_a = boxes_arg(boxes_a, classes_a, ["boxes_a", "classes_a"])?;
    let frame_b = boxes_arg(boxes_b, classes_b, ["boxes_b", "classes_b"])?;
    let (ra, rb) = (
        rect_arg(region_a, "region_a")?,
        rect_arg(region_b, "region_b")?,
    );
    let ignore = ignore_arg(py, min_size, border)?;
    let (a, b) = (detections(&frame_a), detections(&frame_b));
    run_detached(py, || core_disc::pair(&a, &b, &ra, &rb, ignore))
}

/// Prediction Discrepancy of many frame pairs at once (docs/design.md §3).
///
/// The frames' boxes are flat: float `(N, 4)` `boxes`, int `(N,)` `classes`, and int `(F + 1,)`
/// `offsets` (frame `f` owns rows `offsets[f]:offsets[f + 1]`); `pairs` is int `(P, 2)` frame
/// ids (each unordered pair once), `regions_a`, `regions_b` float `(P, 4)` overlap rectangles;
/// with `frame_size` `(width, height)` the regions must lie inside the frame. Returns int64
/// `(P,)` pair discrepancies and float64 `(F,)` per-frame means over the pairs each frame takes
/// part in (0 for none). Runs in parallel without the GIL.
#[pyfunction]
#[pyo3(
    signature = (boxes, classes, offsets, pairs, regions_a, regions_b, min_size = None, border = None, frame_size = None),
    text_signature = "(boxes, classes, offsets, pairs, regions_a, regions_b, min_size=24.0, border=16.0, frame_size=None)"
)]
#[allow(clippy::too_many_arguments)]
pub fn discrepancy_batch<'py>(
    py: Python<'py>,
    boxes: &Bound<'py, PyAny>,
    classes: &Bound<'py, PyAny>,
    offsets: &Bound<'py, PyAny>,
    pairs: &Bound<'py, PyAny>,
    regions_a: &Bound<'py, PyAny>,
    regions_b: &Bound<'py, PyAny>,
    min_size: Option<&Bound<'_, PyAny>>,
    border: Option<&Bound<'_, PyAny>>,
    frame_size: Option<(f64, f64)>,
) -> PyResult<ArrayPair<'py, i64, f64>> {
    let all = boxes_arg(boxes, classes, ["boxes", "classes"])?;
    let offsets = convert::array::<i64>(offsets, "offsets", Some(&[None]))?;
    let pairs = convert::array::<i64>(pairs, "pairs", Some(&[None, Some(2)]))?;
    let p = pairs.shape()[0];
    let ra = convert::array::<f64>(regions_a, "regions_a", Some(&[Some(p), Some(4)]))?;
    let rb = convert::array::<f64>(regions_b, "regions_b", Some(&[Some(p), Some(4)]))?;
    let ignore = ignore_arg(py, min_size, border)?;
    let Detections { boxes, classes } = detections(&all);
    let buffer = Buffer {
        boxes,
        classes,
        offsets: convert::slice(&offsets),
    };
    let (pair_list, _) = convert::slice(&pairs).as_chunks::<2>();
    let (ra, rb) = (rects(convert::slice(&ra)), rects(convert::slice(&rb)));
    let out = run_detached(py, || {
        core_disc::batch(&buffer, pair_list, ra, rb, ignore, frame_size)
    })?;
    let per_pair: Vec<i64> = out.pairs.iter().map(|&v| v as i64).collect();
    Ok((
        PyArray1::from_vec(py, per_pair),
        PyArray1::from_vec(py, out.frames),
    ))
}

/// Class-conditional matching similarity of every pair of images (docs/design.md §4).
///
/// Objects are flat: int `(N,)` `classes`, float32 `(N,)` `scores`, float32 `(N, D)`
/// `features`, int `(M + 1,)` `offsets` per image. Objects scoring `min_score` or less are
/// ignored. Returns the symmetric float32 `(M, M)` similarity in `[-1, 1]`.
#[pyfunction]
#[pyo3(
    signature = (classes, scores, features, offsets, min_score = None),
    text_signature = "(classes, scores, features, offsets, min_score=0.05)"
)]
pub fn ccms<'py>(
    py: Python<'py>,
    classes: &Bound<'py, PyAny>,
    scores: &Bound<'py, PyAny>,
    features: &Bound<'py, PyAny>,
    offsets: &Bound<'py, PyAny>,
    min_score: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let min_score = optional_number(py, min_score, "min_score", 0.05)? as f32;
    let classes = convert::array::<i64>(classes, "classes", Some(&[None]))?;
    let n = classes.len();
    let scores = convert::array::<f32>(scores, "scores", Some(&[Some(n)]))?;
    let features = convert::array::<f32>(features, "features", Some(&[Some(n), None]))?;
    let offsets = convert::array::<i64>(offsets, "offsets", Some(&[None]))?;
    let m = offsets.len().saturating_sub(1);
    let objects = Objects {
        classes: convert::slice(&classes),
        scores: convert::slice(&scores),
        features: convert::slice(&features),
        dim: features.shape()[1],
        offsets: convert::slice(&offsets),
    };
    let matrix = run_detached(py, || core_ccms::ccms(&objects, min_score))?;
    PyArray1::from_vec(py, matrix).reshape([m, m])
}

/// k-medoids on `1 - similarity` with fixed medoids (docs/design.md §4).
///
/// `similarity`: float `(M, M)`; `k`: free medoids to place; `fixed`: point indices that are
/// medoids already (the annotated frames); `seed` seeds the first free medoid when nothing is
/// fixed. Returns int64 `(k,)` free medoids and int64 `(M,)` each point's medoid.
#[pyfunction]
#[pyo3(signature = (similarity, k, fixed = None, seed = None, max_iter = None), text_signature = "(similarity, k, fixed=None, seed=None, max_iter=100)")]
pub fn kmedoids<'py>(
    py: Python<'py>,
    similarity: &Bound<'py, PyAny>,
    k: &Bound<'py, PyAny>,
    fixed: Option<&Bound<'py, PyAny>>,
    seed: Option<&Bound<'py, PyAny>>,
    max_iter: Option<&Bound<'py, PyAny>>,
) -> PyResult<ArrayPair<'py, i64, i64>> {
    let sim = convert::array::<f32>(similarity, "similarity", Some(&[None, None]))?;
    let (m, m2) = (sim.shape()[0], sim.shape()[1]);
    if m != m2 {
        return Err(input_error(
            py,
            format!("similarity: expected a square matrix, got ({m}, {m2})"),
        ));
    }
    let k = convert::count(py, k, "k")?;
    let max_iter = match max_iter {
        Some(v) => convert::count(py, v, "max_iter")?,
        None => 100,
    };
    let fixed: Vec<usize> = match fixed {
        None => Vec::new(),
        Some(f) if f.is_none() => Vec::new(),
        Some(f) => {
            let view = convert::array::<i64>(f, "fixed", Some(&[None]))?;
            convert::slice(&view)
                .iter()
                .map(|&v| {
                    usize::try_from(v)
                        .map_err(|_| input_error(py, format!("fixed: point {v} is negative")))
                })
                .collect::<PyResult<_>>()?
        }
    };
    let seed = convert::seed(py, seed)?;
    let data = convert::slice(&sim);
    let c = run_detached(py, || {
        core_kmedoids::kmedoids(data, m, k, &fixed, seed, max_iter)
    })?;
    let as_i64 = |v: Vec<usize>| v.into_iter().map(|x| x as i64).collect::<Vec<i64>>();
    Ok((
        PyArray1::from_vec(py, as_i64(c.medoids)),
        PyArray1::from_vec(py, as_i64(c.labels)),
    ))
}
