//! Typed errors. Every input error names the field, the value given and what is allowed,
//! so that the Python layer can raise a `ValueError` a user can act on.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum FerroxError {
    /// A user input outside its allowed range.
    #[error("invalid {field} = {value}: {allowed}")]
    InvalidInput {
        field: String,
        value: String,
        allowed: String,
    },
    /// An iterative solver that did not reach its tolerance.
    #[error(
        "{solver} did not converge: relative residual {residual:.3e} after {iterations} iterations (tolerance {tolerance:.1e})"
    )]
    NotConverged {
        solver: String,
        iterations: usize,
        residual: f64,
        tolerance: f64,
    },
    /// A numerical failure (singular matrix, non-finite value) found during a solve.
    #[error("numerical failure in {context}: {detail}")]
    Numerical { context: String, detail: String },
}

pub type Result<T> = std::result::Result<T, FerroxError>;

impl FerroxError {
    pub fn invalid(field: impl Into<String>, value: impl std::fmt::Display, allowed: impl Into<String>) -> Self {
        FerroxError::InvalidInput {
            field: field.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }
}

/// Checks that every component of a vector is finite.
pub fn check_finite3(field: &str, v: [f64; 3]) -> Result<()> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(FerroxError::invalid(field, format!("{v:?}"), "all components must be finite"))
    }
}

/// Checks that every component of a size is finite and strictly positive.
pub fn check_positive3(field: &str, v: [f64; 3]) -> Result<()> {
    if v.iter().all(|x| x.is_finite() && *x > 0.0) {
        Ok(())
    } else {
        Err(FerroxError::invalid(field, format!("{v:?}"), "all components must be finite and > 0"))
    }
}
