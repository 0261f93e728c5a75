//! Polyhedra as dense inequality rows `M v ≤ d`: the regions of the explicit MPC and the
//! cells of its search tree, as the online lookup reads them and the offline tools
//! (`ncs-design`) build them.

/// Dense inequality rows `M v ≤ d` in `dim` variables, row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rows {
    /// Variables.
    pub dim: usize,
    /// `M`, row-major (`len = rows·dim`).
    pub m: Vec<f64>,
    /// `d`.
    pub d: Vec<f64>,
}

impl Rows {
    /// Empty rows in `dim` variables.
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            m: Vec::new(),
            d: Vec::new(),
        }
    }
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.d.len()
    }
    /// No rows.
    pub fn is_empty(&self) -> bool {
        self.d.is_empty()
    }
    /// Row `i` of `M`.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.m[i * self.dim..(i + 1) * self.dim]
    }
    /// Appends `aᵀv ≤ b`.
    pub fn push(&mut self, a: &[f64], b: f64) {
        debug_assert_eq!(a.len(), self.dim);
        self.m.extend_from_slice(a);
        self.d.push(b);
    }
    /// `aᵢᵀv − dᵢ`.
    pub fn residual(&self, i: usize, v: &[f64]) -> f64 {
        dot(self.row(i), v) - self.d[i]
    }
}

/// `aᵀb`.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
