//! The linear control law (3) of the paper, pdot_i = -sum_{j in N_i} P_{g*_ij}(p_i - p_j), i.e.
//! pdot = -L_B p (eq. (4)), as a [`VectorField`] over the matrix-free [`BearingOperator`].

use super::AgentOrdering;
use super::{BearingOperator, FieldBounds, Gather, VectorField};
use crate::formation::Formation;

/// f(t, p) = -L_B p with L_B the bearing Laplacian of the target formation.
#[derive(Debug, Clone)]
pub struct LinearBearingLaw {
    op: BearingOperator,
    bounds: FieldBounds,
}

impl LinearBearingLaw {
    pub fn new(target: &Formation, ordering: AgentOrdering) -> Self {
        Self::from_operator(BearingOperator::with_ordering(target, ordering))
    }

    pub fn from_operator(op: BearingOperator) -> Self {
        let b = op.bounds();
        LinearBearingLaw {
            bounds: FieldBounds {
                spectral_radius_bound: b.spectral_radius_bound,
                lipschitz_bound: b.norm_bound,
                laplacian: Some(b),
            },
            op,
        }
    }

    pub fn operator(&self) -> &BearingOperator {
        &self.op
    }
}

impl VectorField for LinearBearingLaw {
    fn target(&self) -> &BearingOperator {
        &self.op
    }

    fn bounds(&self) -> FieldBounds {
        self.bounds
    }

    fn as_linear(&self) -> Option<&BearingOperator> {
        Some(&self.op)
    }

    fn sweep<G, E>(
        &self,
        _t: f64,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: E,
    ) -> [f64; 3]
    where
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        self.op.sweep_negated(input, out_a, out_b, epilogue)
    }
}
