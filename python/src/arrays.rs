//! Reading numpy arguments: each check fails with a `ValueError` that names the
//! argument (`images[1]: expected dtype uint8, got float32`).

use std::fmt::Display;

use numpy::{Element, PyArrayDyn, PyArrayMethods, PyUntypedArray};
use numpy::{PyArrayDescr, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// `ValueError("{name}: {message}")`.
pub fn arg_error(name: &str, message: impl Display) -> PyErr {
    PyValueError::new_err(format!("{name}: {message}"))
}

/// A `dataset=` argument: `semantickitti` or `kitti360`.
pub fn dataset_arg(dataset: &str) -> PyResult<sphere::data::Dataset> {
    dataset.parse().map_err(|e: String| arg_error("dataset", e))
}

fn dtype_name(d: &Bound<'_, PyArrayDescr>) -> String {
    d.str()
        .map(|s| s.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// Calls `f(shape, elements)` on a C-contiguous numpy array of element type `T`,
/// reading its buffer in place (no copy).
pub fn with_array<'py, T: Element, R>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    f: impl FnOnce(&[usize], &[T]) -> PyResult<R>,
) -> PyResult<R> {
    let untyped = obj.cast::<PyUntypedArray>().map_err(|_| {
        let ty = obj
            .get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_default();
        arg_error(name, format!("expected a numpy array, got {ty}"))
    })?;
    let arr = untyped.cast::<PyArrayDyn<T>>().map_err(|_| {
        arg_error(
            name,
            format!(
                "expected dtype {}, got {}",
                dtype_name(&numpy::dtype::<T>(obj.py())),
                dtype_name(&untyped.dtype())
            ),
        )
    })?;
    if !arr.is_c_contiguous() {
        return Err(arg_error(
            name,
            "the array is not C-contiguous (pass np.ascontiguousarray(...))",
        ));
    }
    let ro = arr.try_readonly().map_err(|e| arg_error(name, e))?;
    let data = ro.as_slice().map_err(|e| arg_error(name, e))?;
    f(arr.shape(), data)
}

/// Checks a shape against a pattern (`None` = any length along that axis).
pub fn check_shape(
    name: &str,
    shape: &[usize],
    want: &[Option<usize>],
    what: &str,
) -> PyResult<()> {
    let ok = shape.len() == want.len()
        && shape
            .iter()
            .zip(want)
            .all(|(&s, w)| w.is_none_or(|w| w == s));
    if ok {
        Ok(())
    } else {
        Err(arg_error(
            name,
            format!("expected shape {what}, got {shape:?}"),
        ))
    }
}

/// A 3x4 (or, with `square_ok`, 4x4 whose last row is 0 0 0 1) matrix of any numeric
/// dtype or nested sequence, as f64 rows.
pub fn matrix34(obj: &Bound<'_, PyAny>, name: &str, square_ok: bool) -> PyResult<[[f64; 4]; 3]> {
    let np = obj.py().import("numpy")?;
    let arr = np
        .call_method1("asarray", (obj, "float64"))
        .map_err(|e| arg_error(name, format!("not a numeric matrix ({e})")))?;
    let arr = np.call_method1("ascontiguousarray", (arr,))?;
    with_array::<f64, _>(&arr, name, |shape, v| {
        let rows = match shape {
            [3, 4] => 3,
            [4, 4] if square_ok => 4,
            [12] => 3,
            [16] if square_ok => 4,
            _ => {
                let want = if square_ok {
                    "(3, 4) or (4, 4)"
                } else {
                    "(3, 4)"
                };
                return Err(arg_error(
                    name,
                    format!("expected shape {want}, got {shape:?}"),
                ));
            }
        };
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(arg_error(
                name,
                format!("element {i} is not finite ({})", v[i]),
            ));
        }
        if rows == 4 && v[12..16] != [0.0, 0.0, 0.0, 1.0] {
            return Err(arg_error(
                name,
                format!(
                    "a 4x4 rigid transform ends in 0 0 0 1, got {:?}",
                    &v[12..16]
                ),
            ));
        }
        let mut m = [[0.0; 4]; 3];
        for r in 0..3 {
            m[r].copy_from_slice(&v[r * 4..r * 4 + 4]);
        }
        Ok(m)
    })
}
