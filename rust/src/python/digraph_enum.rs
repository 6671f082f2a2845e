//! Bindings for `crate::digraph_enum` (the digraph atlas's enumeration and batch rows):
//! conversion only. The enumeration and the batch rows run under `guard::run` (interruptible by
//! Ctrl-C), one canonical form under `guard::detach`.

use super::generic::{count_arg, u64_arg};
use crate::digraph_enum::{self, AtlasRow};
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn masks_arg(masks: &PyReadonlyArray1<'_, i64>) -> PyResult<Vec<u64>> {
    let v = masks.as_slice().map_err(|_| {
        super::FormationError::new_err(
            "masks must be a C-contiguous, aligned int64 array (numpy.require(masks, numpy.int64, 'CA'))",
        )
    })?;
    v.iter()
        .map(|&x| {
            u64::try_from(x)
                .map_err(|_| super::FormationError::new_err(format!("masks must be >= 0; got {x}")))
        })
        .collect()
}

/// Canonical masks of all digraphs on n (2..=6) agents up to isomorphism, by (m, mask); int64.
#[pyfunction]
fn canonical_digraph_masks<'py>(
    py: Python<'py>,
    n: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let n = count_arg(n, "n")?;
    let classes = super::guard::run(py, || digraph_enum::canonical_digraphs(n))??;
    Ok(classes
        .into_iter()
        .map(|x| x as i64)
        .collect::<Vec<i64>>()
        .into_pyarray(py))
}

/// Canonical form (smallest mask over all relabellings) of one digraph mask on n <= 8 agents.
#[pyfunction]
fn canonical_digraph_mask(
    py: Python<'_>,
    n: &Bound<'_, PyAny>,
    mask: &Bound<'_, PyAny>,
) -> PyResult<u64> {
    let (n, mask) = (count_arg(n, "n")?, u64_arg(mask, "mask")?);
    Ok(super::guard::detach(py, || {
        digraph_enum::canonical_mask(n, mask)
    })?)
}

/// The atlas columns of a batch of masks, as a dict of numpy arrays (same order as `masks`).
#[pyfunction]
#[pyo3(signature = (n, d, masks, *, seed, bound, trials, parallel = true))]
#[allow(clippy::too_many_arguments)]
fn atlas_rows<'py>(
    py: Python<'py>,
    n: &Bound<'py, PyAny>,
    d: &Bound<'py, PyAny>,
    masks: PyReadonlyArray1<'py, i64>,
    seed: &Bound<'py, PyAny>,
    bound: &Bound<'py, PyAny>,
    trials: &Bound<'py, PyAny>,
    parallel: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let (n, d) = (count_arg(n, "n")?, count_arg(d, "d")?);
    let (seed, bound) = (u64_arg(seed, "seed")?, u64_arg(bound, "bound")?);
    let trials = u32::try_from(u64_arg(trials, "trials")?).unwrap_or(u32::MAX);
    let masks = masks_arg(&masks)?;
    let rows: Vec<AtlasRow> = super::guard::run(py, || {
        digraph_enum::atlas_rows(n, d, &masks, seed, bound, trials, parallel)
    })??;
    let out = PyDict::new(py);
    let ints = |f: fn(&AtlasRow) -> usize| rows.iter().map(|r| f(r) as i64).collect::<Vec<i64>>();
    let bools = |f: fn(&AtlasRow) -> bool| rows.iter().map(f).collect::<Vec<bool>>();
    out.set_item("m", ints(|r| r.m).into_pyarray(py))?;
    out.set_item(
        "generically_rigid",
        bools(|r| r.generically_rigid).into_pyarray(py),
    )?;
    out.set_item(
        "generically_persistent",
        bools(|r| r.generically_persistent).into_pyarray(py),
    )?;
    out.set_item(
        "max_out_degree",
        ints(|r| r.max_out_degree).into_pyarray(py),
    )?;
    out.set_item(
        "rigidity_nullity",
        ints(|r| r.rigidity_nullity).into_pyarray(py),
    )?;
    out.set_item(
        "laplacian_nullity",
        ints(|r| r.laplacian_nullity).into_pyarray(py),
    )?;
    out.set_item("acyclic", bools(|r| r.acyclic).into_pyarray(py))?;
    Ok(out)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(canonical_digraph_masks, m)?)?;
    m.add_function(wrap_pyfunction!(canonical_digraph_mask, m)?)?;
    m.add_function(wrap_pyfunction!(atlas_rows, m)?)?;
    m.add("MAX_ENUM_AGENTS", digraph_enum::MAX_ENUM_AGENTS)?;
    Ok(())
}
