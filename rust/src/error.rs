//! One error type for the whole core, mapped by the binding layer to one Python exception
//! hierarchy rooted at `bearingrs.BearingrsError` (a `ValueError`):
//!
//! | variant            | Python exception      | meaning                                              |
//! |--------------------|-----------------------|------------------------------------------------------|
//! | `InvalidInput`     | `FormationError`      | positions / edges / a configuration are not valid    |
//! | `InvalidParameter` | `ParameterError`      | an option (rtol, dt, seed, ordering, budget) is not  |
//! | `TooLarge`         | `ResourceLimitError`  | the request would not fit in memory / a size limit   |
//! | `Numerical`        | `NumericalError`      | a decomposition failed or produced non-finite values |
//! | `Interrupted`      | `KeyboardInterrupt`   | the caller's interrupt token stopped the computation |

use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum BearingError {
    /// The input does not describe a valid formation; the message names the agent or edge.
    InvalidInput(String),
    /// An option that is not about the formation (tolerance, step, seed, ordering, budget).
    InvalidParameter(String),
    /// The request is valid but exceeds a memory or size limit; the message names the size.
    TooLarge(String),
    /// A decomposition failed to converge or produced non-finite values.
    Numerical(String),
    /// The computation was stopped at a checkpoint by its interrupt token (`crate::interrupt`).
    Interrupted,
}

pub type Result<T> = std::result::Result<T, BearingError>;

impl BearingError {
    /// Invalid formation data (positions, edges, a configuration).
    pub fn invalid(msg: impl Into<String>) -> Self {
        BearingError::InvalidInput(msg.into())
    }
    /// Invalid option (not about the formation itself).
    pub fn parameter(msg: impl Into<String>) -> Self {
        BearingError::InvalidParameter(msg.into())
    }
    /// A request larger than memory or a documented size limit.
    pub fn too_large(msg: impl Into<String>) -> Self {
        BearingError::TooLarge(msg.into())
    }
    pub fn numerical(msg: impl Into<String>) -> Self {
        BearingError::Numerical(msg.into())
    }
}

impl fmt::Display for BearingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BearingError::InvalidInput(m)
            | BearingError::InvalidParameter(m)
            | BearingError::TooLarge(m) => write!(f, "{m}"),
            BearingError::Numerical(m) => write!(f, "numerical failure: {m}"),
            BearingError::Interrupted => write!(f, "interrupted"),
        }
    }
}

impl std::error::Error for BearingError {}

/// A zero-initialised vector of `len` elements, or `TooLarge` instead of aborting the process
/// when the allocation fails (Rust's default on allocation failure is to abort, which would kill
/// the Python interpreter).
pub fn try_vec<T: Clone>(value: T, len: usize, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len).map_err(|_| {
        BearingError::too_large(format!(
            "{what}: cannot allocate {len} elements ({} bytes)",
            len.saturating_mul(std::mem::size_of::<T>())
        ))
    })?;
    v.resize(len, value);
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn try_vec_reports_impossible_allocations_instead_of_aborting() {
        assert_eq!(try_vec(0u8, 3, "x").unwrap(), vec![0, 0, 0]);
        match try_vec(0u64, usize::MAX / 4, "reverse adjacency") {
            Err(BearingError::TooLarge(m)) => assert!(m.contains("reverse adjacency"), "{m}"),
            other => panic!("expected TooLarge, got {other:?}"),
        }
    }
}
