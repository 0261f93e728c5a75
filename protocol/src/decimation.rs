//! Min/max decimation of telemetry windows: which of a window's ticks are sent.
//!
//! A telemetry window ([`crate::Telemetry`], [`crate::ActuatorTelemetry`]) is sent as a few of
//! its ticks, not an average: the last, and for each channel (an output, an input, a delay, a
//! buffer depth) the ticks holding its minimum and its maximum, so that a peak between two
//! windows is never lost. The senders (the controller, the actuator) and the web service's
//! slower subscribers choose the points with the one function here.

/// The indices of `len` items to keep: the last, then for each channel `c < channels` the
/// items holding its minimum and its maximum (`value(i, c)`, `None` where item `i` has no
/// value for `c`), the first occurrence on ties; sorted and without repeats, at most `cap`
/// (the last item and the earlier channels first when there are more).
pub fn extreme_indices(
    len: usize,
    channels: usize,
    cap: usize,
    value: impl Fn(usize, usize) -> Option<f64>,
) -> Vec<usize> {
    let mut chosen = Vec::new();
    if len == 0 || cap == 0 {
        return chosen;
    }
    chosen.push(len - 1);
    for c in 0..channels {
        let mut min: Option<(usize, f64)> = None;
        let mut max: Option<(usize, f64)> = None;
        for i in 0..len {
            let Some(v) = value(i, c) else { continue };
            if min.is_none_or(|(_, m)| v < m) {
                min = Some((i, v));
            }
            if max.is_none_or(|(_, m)| v > m) {
                max = Some((i, v));
            }
        }
        for (i, _) in [min, max].into_iter().flatten() {
            if !chosen.contains(&i) && chosen.len() < cap {
                chosen.push(i);
            }
        }
    }
    chosen.sort_unstable();
    chosen
}

/// The `q` quantile (nearest rank) of `values`, which it reorders; 0 when empty.
pub fn percentile(values: &mut [i64], q: f64) -> i64 {
    if values.is_empty() {
        return 0;
    }
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len()) - 1;
    *values.select_nth_unstable(rank).1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extremes_keep_the_last_and_each_channels_minimum_and_maximum() {
        let v = [3.0, 9.0, -2.0, 4.0, 5.0];
        let chosen = extreme_indices(v.len(), 1, 16, |i, _| Some(v[i]));
        assert_eq!(chosen, [1, 2, 4]);
        assert_eq!(
            extreme_indices(0, 1, 16, |_, _| Some(0.0)),
            Vec::<usize>::new()
        );
        // The cap keeps the last first.
        assert_eq!(extreme_indices(v.len(), 1, 2, |i, _| Some(v[i])), [2, 4]);
    }

    #[test]
    fn the_percentile_is_the_nearest_rank() {
        let mut v = [5, 1, 4, 2, 3];
        assert_eq!(percentile(&mut v, 0.5), 3);
        assert_eq!(percentile(&mut v, 0.99), 5);
        assert_eq!(percentile(&mut [], 0.99), 0);
    }
}
