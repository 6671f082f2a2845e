//! One error type for the whole core. The binding layer maps it to Python exceptions
//! (`FormationError`, a `ValueError`, for bad input; `NumericalError` for failed decompositions).

use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum BearingError {
    /// The input does not describe a valid formation; the message names the agent or edge.
    InvalidInput(String),
    /// A decomposition failed to converge or produced non-finite values.
    Numerical(String),
}

pub type Result<T> = std::result::Result<T, BearingError>;

impl BearingError {
    pub fn invalid(msg: impl Into<String>) -> Self {
        BearingError::InvalidInput(msg.into())
    }
    pub fn numerical(msg: impl Into<String>) -> Self {
        BearingError::Numerical(msg.into())
    }
}

impl fmt::Display for BearingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BearingError::InvalidInput(m) => write!(f, "{m}"),
            BearingError::Numerical(m) => write!(f, "numerical failure: {m}"),
        }
    }
}

impl std::error::Error for BearingError {}
