//! A sparse Cholesky factorization whose memory is checked before it is allocated.
//!
//! faer's `Llt::try_new_with_symbolic` reserves the factor with `try_reserve`, which on Linux
//! (over-commit) succeeds for almost any size; the process is then killed by the OOM killer (or
//! aborts) while the factor is being filled. [`CheckedLlt`] runs the symbolic analysis first,
//! reads the factor's size from it (`len_val`, the entries of L) and faer's workspace
//! requirement, and refuses with `TooLarge` (`ResourceLimitError`) when they exceed the available
//! memory (`generic::check_working_memory`, the library's one measure of it); only then does it
//! factor. Same numbers as faer's `Llt` (the same symbolic and numeric routines).

use crate::error::{BearingError, Result};
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::solvers::LltError;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, LltRef, SymbolicCholesky, SymmetricOrdering,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Side};
use std::sync::Arc;

/// The L L^T factor of a symmetric positive definite sparse matrix (lower triangle given).
pub struct CheckedLlt {
    /// Shared: a second numeric factorization of the same pattern (another shift) reuses it.
    symbolic: Arc<SymbolicCholesky<usize>>,
    values: Vec<f64>,
}

/// Bytes of the numeric factorization: the factor's values and faer's workspace.
pub fn llt_bytes(factor_entries: usize, scratch: StackReq) -> f64 {
    8.0 * factor_entries as f64 + scratch.size_bytes() as f64
}

impl CheckedLlt {
    /// Symbolic analysis (faer's AMD ordering), memory check, numeric factorization. `what`
    /// names the matrix in the messages. The outer error is a refusal (memory) or a failed
    /// symbolic analysis; the inner one is faer's numeric failure (not positive definite), for
    /// the caller to explain.
    pub fn new(
        pattern: SymbolicSparseColMatRef<'_, usize>,
        values: &[f64],
        what: &str,
    ) -> Result<std::result::Result<Self, LltError>> {
        let symbolic = Self::symbolic(pattern, SymmetricOrdering::Amd, what)?;
        Self::with_symbolic(Arc::new(symbolic), pattern, values, what)
    }

    /// The symbolic analysis of `pattern` (lower triangle) under a fill-reducing `ordering`.
    pub fn symbolic(
        pattern: SymbolicSparseColMatRef<'_, usize>,
        ordering: SymmetricOrdering<'_, usize>,
        what: &str,
    ) -> Result<SymbolicCholesky<usize>> {
        factorize_symbolic_cholesky(pattern, Side::Lower, ordering, Default::default()).map_err(
            |e| BearingError::numerical(format!("symbolic Cholesky of {what} failed: {e:?}")),
        )
    }

    /// Memory check and numeric factorization of `values` on `pattern`, whose symbolic
    /// analysis is `symbolic` (see [`Self::new`] for the errors).
    pub fn with_symbolic(
        symbolic: Arc<SymbolicCholesky<usize>>,
        pattern: SymbolicSparseColMatRef<'_, usize>,
        values: &[f64],
        what: &str,
    ) -> Result<std::result::Result<Self, LltError>> {
        let par = faer::get_global_parallelism();
        let scratch = symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default());
        let entries = symbolic.len_val();
        crate::generic::check_working_memory(
            &format!(
                "the sparse Cholesky factorization of {what} (dimension {}, {entries} entries in its factor L)",
                pattern.nrows()
            ),
            llt_bytes(entries, scratch),
        )?;
        let mut l = Vec::new();
        l.try_reserve_exact(entries).map_err(|_| {
            BearingError::too_large(format!("cannot allocate the Cholesky factor of {what}"))
        })?;
        l.resize(entries, 0.0);
        let mut mem = MemBuffer::try_new(scratch).map_err(|_| {
            BearingError::too_large(format!("cannot allocate the Cholesky workspace of {what}"))
        })?;
        let numeric = symbolic.factorize_numeric_llt::<f64>(
            &mut l,
            SparseColMatRef::new(pattern, values),
            Side::Lower,
            Default::default(),
            par,
            MemStack::new(&mut mem),
            Default::default(),
        );
        if let Err(e) = numeric {
            return Ok(Err(e));
        }
        Ok(Ok(CheckedLlt {
            symbolic,
            values: l,
        }))
    }

    /// The symbolic analysis this factor was computed on.
    pub fn symbolic_analysis(&self) -> &Arc<SymbolicCholesky<usize>> {
        &self.symbolic
    }

    /// Entries of the factor L.
    pub fn factor_entries(&self) -> usize {
        self.values.len()
    }

    /// Overwrites `rhs` with A^{-1} rhs.
    pub fn solve_in_place(&self, rhs: MatMut<'_, f64>) {
        let par = faer::get_global_parallelism();
        let mut mem = MemBuffer::new(
            self.symbolic
                .solve_in_place_scratch::<f64>(rhs.ncols(), par),
        );
        LltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            rhs,
            par,
            MemStack::new(&mut mem),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    /// Lower triangle (CSC) of the n x n tridiagonal matrix [-1, 4, -1].
    fn tridiagonal(n: usize) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
        let (mut col_ptr, mut row_idx, mut vals) = (vec![0], vec![], vec![]);
        for c in 0..n {
            row_idx.push(c);
            vals.push(4.0);
            if c + 1 < n {
                row_idx.push(c + 1);
                vals.push(-1.0);
            }
            col_ptr.push(row_idx.len());
        }
        (col_ptr, row_idx, vals)
    }

    #[test]
    fn solves_like_the_dense_inverse_and_estimates_its_factor_size() {
        let n = 50;
        let (col_ptr, row_idx, vals) = tridiagonal(n);
        let pattern = SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx);
        let llt = CheckedLlt::new(pattern, &vals, "T").unwrap().unwrap();
        // A tridiagonal matrix has no fill: L has the n diagonal and n - 1 subdiagonal entries
        // (faer may store a supernodal or simplicial layout, never fewer entries).
        assert!(
            llt.factor_entries() >= 2 * n - 1,
            "{}",
            llt.factor_entries()
        );
        assert!(llt.factor_entries() <= n * n);
        let mut x = Mat::<f64>::from_fn(n, 1, |i, _| (i + 1) as f64);
        llt.solve_in_place(x.as_mut());
        // Residual of A x = b.
        for i in 0..n {
            let mut ax = 4.0 * x[(i, 0)];
            if i > 0 {
                ax -= x[(i - 1, 0)];
            }
            if i + 1 < n {
                ax -= x[(i + 1, 0)];
            }
            assert!((ax - (i + 1) as f64).abs() < 1e-12);
        }
    }

    #[test]
    fn a_factor_larger_than_the_available_memory_is_refused_with_its_size() {
        let e = crate::generic::check_working_memory_against(
            "the sparse Cholesky factorization of T",
            llt_bytes(1_000_000, StackReq::new::<f64>(1000)),
            Some(1 << 20),
        )
        .unwrap_err();
        assert!(matches!(e, BearingError::TooLarge(_)), "{e:?}");
        let text = e.to_string();
        assert!(
            text.contains("8.008e6 bytes") && text.contains("1.049e6 bytes are available"),
            "{text}"
        );
        assert!(crate::generic::check_working_memory_against("x", 1e6, Some(1 << 20)).is_ok());
        assert!(crate::generic::check_working_memory_against("x", 1e30, None).is_ok());
        assert!(crate::generic::check_working_memory_against("x", f64::NAN, Some(1)).is_err());
    }

    #[test]
    fn not_positive_definite_is_the_inner_error() {
        let (col_ptr, row_idx, mut vals) = tridiagonal(5);
        vals.iter_mut().for_each(|v| *v = -*v);
        let pattern = SymbolicSparseColMatRef::new_checked(5, 5, &col_ptr, None, &row_idx);
        assert!(CheckedLlt::new(pattern, &vals, "T").unwrap().is_err());
    }
}
