//! Min/max decimation of a time series to the pixel columns of a plot.
//!
//! A command that switches at 1 kHz has thousands of samples per pixel column; drawing
//! them all is slow and drawing every n-th sample shows an arbitrary subset (or nothing).
//! Keeping the smallest and largest sample of every column keeps the envelope, so the
//! chattering renders as a filled band, and bounds the work at two points per column.

/// Reduces `(t, y)` to at most two points per column plus the first and last sample.
///
/// The time span from the first to the last finite sample is cut into `columns` equal
/// columns; sample `i` falls in column `floor((t[i] − t_first) / (t_last − t_first) ·
/// columns)` (the last sample in the last column). For every column the samples with the
/// smallest and the largest `y` are kept, in time order, so a line through the result
/// sweeps the whole band. Samples whose `t` or `y` is not finite are skipped (a gap is drawn
/// as a straight line across it). `t` must be non-decreasing. If there are at most
/// `2 · columns` finite samples they are all returned.
pub(crate) fn decimate_min_max(t: &[f64], y: &[f64], columns: usize) -> Vec<(f64, f64)> {
    let n = t.len().min(y.len());
    let finite = |i: usize| t[i].is_finite() && y[i].is_finite();
    let Some(first) = (0..n).find(|&i| finite(i)) else {
        return Vec::new();
    };
    let last = (0..n).rev().find(|&i| finite(i)).unwrap_or(first);
    let columns = columns.max(1);
    let finite_count = (first..=last).filter(|&i| finite(i)).count();
    if finite_count <= 2 * columns {
        return (first..=last).filter(|&i| finite(i)).map(|i| (t[i], y[i])).collect();
    }

    let t_first = t[first];
    let span = t[last] - t_first;
    // The same expression as in the doc comment, so a test can recompute the columns.
    let column_of = |time: f64| {
        if span > 0.0 {
            (((time - t_first) / span * columns as f64) as usize).min(columns - 1)
        } else {
            0
        }
    };
    let mut out = Vec::with_capacity(2 * columns + 2);
    let mut last_pushed: Option<usize> = None;
    let mut push = |out: &mut Vec<(f64, f64)>, i: usize| {
        if last_pushed != Some(i) {
            out.push((t[i], y[i]));
            last_pushed = Some(i);
        }
    };
    push(&mut out, first);

    // Current column and the indices of its extremes.
    let mut column = usize::MAX;
    let (mut i_min, mut i_max) = (first, first);
    for i in first..=last {
        if !finite(i) {
            continue;
        }
        let c = column_of(t[i]);
        if c != column {
            if column != usize::MAX {
                push(&mut out, i_min.min(i_max));
                push(&mut out, i_min.max(i_max));
            }
            column = c;
            i_min = i;
            i_max = i;
        } else {
            if y[i] < y[i_min] {
                i_min = i;
            }
            if y[i] > y[i_max] {
                i_max = i;
            }
        }
    }
    push(&mut out, i_min.min(i_max));
    push(&mut out, i_min.max(i_max));
    push(&mut out, last);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift64*: deterministic, seeded, no dependency.
    struct Rng(u64);
    impl Rng {
        fn next_f64(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn below(&mut self, n: usize) -> usize {
            (self.next_f64() * n as f64) as usize % n.max(1)
        }
    }

    /// Column of a time, computed independently of the implementation's loop.
    fn column_of(t: &[f64], time: f64, columns: usize) -> usize {
        let (t0, t1) = (t[0], t[t.len() - 1]);
        if t1 <= t0 {
            return 0;
        }
        (((time - t0) / (t1 - t0) * columns as f64).floor() as usize).min(columns - 1)
    }

    #[test]
    fn keeps_min_and_max_of_every_column_on_random_data() {
        let mut rng = Rng(0x5eed_1234_abcd_0001);
        for case in 0..300 {
            let n = 1 + rng.below(5000);
            let columns = 1 + rng.below(400);
            let mut t = Vec::with_capacity(n);
            let mut now = rng.next_f64() * 10.0 - 5.0;
            for _ in 0..n {
                // Repeated times (steps of 0) happen in traces that log twice per tick.
                if rng.below(10) != 0 {
                    now += rng.next_f64() * 0.01;
                }
                t.push(now);
            }
            let y: Vec<f64> = (0..n)
                .map(|i| {
                    let chatter = if rng.below(2) == 0 { -1.0 } else { 1.0 };
                    (i as f64 * 0.01).sin() + chatter * rng.next_f64() * 3.0
                })
                .collect();
            let out = decimate_min_max(&t, &y, columns);

            assert!(out.len() <= 2 * columns + 2, "case {case}: {} points", out.len());
            assert_eq!(out.first(), Some(&(t[0], y[0])), "case {case}: first kept");
            assert_eq!(out.last(), Some(&(t[n - 1], y[n - 1])), "case {case}: last kept");
            assert!(out.windows(2).all(|w| w[0].0 <= w[1].0), "case {case}: time order");
            if n <= 2 * columns {
                assert_eq!(out.len(), n, "case {case}: short series kept whole");
                continue;
            }
            let mut lo = vec![f64::INFINITY; columns];
            let mut hi = vec![f64::NEG_INFINITY; columns];
            for i in 0..n {
                let c = column_of(&t, t[i], columns);
                lo[c] = lo[c].min(y[i]);
                hi[c] = hi[c].max(y[i]);
            }
            let kept =
                |c: usize, v: f64| out.iter().any(|&(time, value)| value == v && column_of(&t, time, columns) == c);
            for c in 0..columns {
                if lo[c].is_finite() {
                    assert!(kept(c, lo[c]), "case {case}: min of column {c} lost");
                    assert!(kept(c, hi[c]), "case {case}: max of column {c} lost");
                }
            }
        }
    }

    #[test]
    fn a_chattering_signal_keeps_its_band() {
        let t: Vec<f64> = (0..100_000).map(|i| i as f64 * 1e-3).collect();
        let y: Vec<f64> = (0..100_000).map(|i| if i % 2 == 0 { 20.0 } else { -20.0 }).collect();
        let out = decimate_min_max(&t, &y, 500);
        assert!(out.len() <= 1002);
        // Every column still reaches both rails.
        let high = out.iter().filter(|p| p.1 == 20.0).count();
        let low = out.iter().filter(|p| p.1 == -20.0).count();
        assert!(high >= 500 && low >= 500, "{high} high and {low} low points");
    }

    #[test]
    fn non_finite_samples_are_skipped_and_all_nan_is_empty() {
        let t = [0.0, 1.0, 2.0, 3.0];
        let y = [f64::NAN, 1.0, f64::INFINITY, 2.0];
        assert_eq!(decimate_min_max(&t, &y, 10), vec![(1.0, 1.0), (3.0, 2.0)]);
        assert!(decimate_min_max(&t, &[f64::NAN; 4], 10).is_empty());
        assert!(decimate_min_max(&[], &[], 10).is_empty());
    }

    #[test]
    fn zero_columns_and_a_zero_time_span_do_not_panic() {
        let t = [1.0; 10];
        let y: Vec<f64> = (0..10).map(f64::from).collect();
        let out = decimate_min_max(&t, &y, 0);
        assert!(out.contains(&(1.0, 0.0)) && out.contains(&(1.0, 9.0)));
    }
}
