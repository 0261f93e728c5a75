//! Bounded, index-tagged history of vectors.
//!
//! The controller keeps its output and input histories by *sample index*, not by arrival order:
//! a late packet fills its own slot, an estimate is overwritten by the measurement of the same
//! index, and nothing grows with the run length. Each slot remembers which index it holds, so a
//! slot that wrapped around is recognised as stale instead of silently aliasing an old sample.
//!
//! Indices are `i64`: the recursions look back before the first sample, and every index `< 0`
//! reads as the plant at rest (zero, and "measured"), as in the thesis's test vectors.

/// What a history slot holds.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum SlotState {
    /// Never written (or overwritten by a newer index).
    Empty,
    /// Filled by a model estimate or a provisional value.
    Estimated,
    /// Filled by a measurement (or, for inputs, an actuator report).
    Measured,
}

/// A ring of `capacity` vectors of length `width`, each tagged with the sample index it holds.
#[derive(Clone, Debug)]
pub struct IndexedRing {
    width: usize,
    capacity: usize,
    values: Vec<f64>,
    tags: Vec<i64>,
    states: Vec<SlotState>,
    zero: Vec<f64>,
}

impl IndexedRing {
    /// A ring of `capacity` slots (at least 1) of `width` values each.
    pub fn new(width: usize, capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            width,
            capacity,
            values: vec![0.0; width * capacity],
            tags: vec![i64::MIN; capacity],
            states: vec![SlotState::Empty; capacity],
            zero: vec![0.0; width],
        }
    }

    /// Number of values per slot.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Number of slots.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    fn slot(&self, index: i64) -> usize {
        // rem_euclid keeps negative indices in range; capacity fits in i64 for any real ring.
        index.rem_euclid(self.capacity as i64) as usize
    }

    /// State of the slot for `index`. Negative indices are the plant at rest: `Measured`.
    pub fn state(&self, index: i64) -> SlotState {
        if index < 0 {
            return SlotState::Measured;
        }
        let s = self.slot(index);
        if self.tags[s] == index {
            self.states[s]
        } else {
            SlotState::Empty
        }
    }

    /// The values at `index`; zeros for negative, empty or stale slots.
    pub fn get(&self, index: i64) -> &[f64] {
        if index < 0 {
            return &self.zero;
        }
        let s = self.slot(index);
        if self.tags[s] == index {
            &self.values[s * self.width..(s + 1) * self.width]
        } else {
            &self.zero
        }
    }

    /// Writes `values` (length `width`) at `index` with `state`. Negative indices are ignored.
    pub fn set(&mut self, index: i64, values: &[f64], state: SlotState) {
        if index < 0 {
            return;
        }
        let s = self.slot(index);
        self.values[s * self.width..(s + 1) * self.width].copy_from_slice(&values[..self.width]);
        self.tags[s] = index;
        self.states[s] = state;
    }

    /// Copies the values at `index` into `out` (length `width`).
    pub fn copy_to(&self, index: i64, out: &mut [f64]) {
        out[..self.width].copy_from_slice(self.get(index));
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.tags.fill(i64::MIN);
        self.states.fill(SlotState::Empty);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn negative_indices_are_rest() {
        let r = IndexedRing::new(2, 4);
        assert_eq!(r.get(-3), &[0.0, 0.0]);
        assert_eq!(r.state(-1), SlotState::Measured);
        assert_eq!(r.state(0), SlotState::Empty);
    }

    #[test]
    fn wrapped_slots_read_as_empty() {
        let mut r = IndexedRing::new(1, 4);
        r.set(1, &[1.0], SlotState::Measured);
        assert_eq!(r.get(1), &[1.0]);
        r.set(5, &[5.0], SlotState::Estimated);
        assert_eq!(r.state(1), SlotState::Empty);
        assert_eq!(r.get(1), &[0.0]);
        assert_eq!(r.get(5), &[5.0]);
        assert_eq!(r.state(5), SlotState::Estimated);
    }
}
