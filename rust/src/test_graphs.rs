//! Graphs shared by the unit tests of several modules.

/// Edges of the side x side grid (agent r * side + c) with its right, up and rising-diagonal
/// edges, plus the falling diagonals when `both_diagonals`: rigid in the plane (a triangulated
/// square grid), with redundant edges in the second case.
pub fn triangulated_grid(side: usize, both_diagonals: bool) -> Vec<[usize; 2]> {
    let id = |r: usize, c: usize| r * side + c;
    let mut edges = Vec::new();
    for r in 0..side {
        for c in 0..side {
            if c + 1 < side {
                edges.push([id(r, c), id(r, c + 1)]);
            }
            if r + 1 < side {
                edges.push([id(r, c), id(r + 1, c)]);
            }
            if r + 1 < side && c + 1 < side {
                edges.push([id(r, c), id(r + 1, c + 1)]);
                if both_diagonals {
                    edges.push([id(r + 1, c), id(r, c + 1)]);
                }
            }
        }
    }
    edges
}
