//! The legs of a run as the report draws them: which leg a sample of the trace belongs to,
//! and the pairs of all legs. The legs are `summary.json`'s ([`crate::summary::Summary::leg_list`]:
//! a summary written before legs existed is one leg from `t2_s` with `pairs`).

use crate::mission::VehicleName;
use crate::summary::LegSummary;

/// The leg a sample at mission time `t_s` belongs to: the last leg started at or before it
/// (the first leg for earlier instants); `legs` in order.
pub(crate) fn leg_at(legs: &[LegSummary], t_s: f64) -> usize {
    legs.partition_point(|leg| leg.t_start_s <= t_s).saturating_sub(1)
}

/// For each leg, the range of the samples whose mission times are `t_s` (non-decreasing: the
/// time base's `τ`) that belong to it by [`leg_at`]; the ranges tile `0..t_s.len()`.
pub(crate) fn sample_ranges(legs: &[LegSummary], t_s: &[f64]) -> Vec<std::ops::Range<usize>> {
    let starts: Vec<usize> =
        (0..legs.len()).map(|k| if k == 0 { 0 } else { t_s.partition_point(|&t| t < legs[k].t_start_s) }).collect();
    (0..legs.len())
        .map(|k| {
            let end = starts.get(k + 1).copied().unwrap_or(t_s.len());
            starts[k]..end.max(starts[k])
        })
        .collect()
}

/// Every pair of any leg, in order of first appearance (a leg's shape may name pairs the
/// previous ones did not).
pub(crate) fn pair_union(legs: &[LegSummary]) -> Vec<[VehicleName; 2]> {
    // A set beside the list: 1000 vehicles' half a million pairs, each looked up in the list,
    // took the report hours.
    let mut seen: std::collections::HashSet<&[VehicleName; 2]> = std::collections::HashSet::new();
    let mut union: Vec<[VehicleName; 2]> = Vec::new();
    for pair in legs.iter().flat_map(|leg| &leg.pairs) {
        if seen.insert(&pair.pair) {
            union.push(pair.pair.clone());
        }
    }
    union
}

/// Each leg's desired distances by pair, for lookups in time independent of the pair count.
pub(crate) fn desired_by_pair(legs: &[LegSummary]) -> Vec<std::collections::HashMap<&[VehicleName; 2], f64>> {
    legs.iter().map(|leg| leg.pairs.iter().map(|p| (&p.pair, p.desired_distance_m)).collect()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::summary::{PairSpec, Summary};

    fn leg(index: usize, t_start_s: f64, t_end_s: f64, pairs: &[([u8; 2], f64)]) -> LegSummary {
        LegSummary {
            index,
            t_start_s,
            t_end_s,
            shape_from_s: t_start_s + 1.0,
            shape_error_max_m: None,
            shape_error_rms_m: None,
            true_shape_error_max_m: None,
            true_shape_error_rms_m: None,
            pairs: pairs
                .iter()
                .map(|&(pair, desired_distance_m)| PairSpec { pair: pair.map(VehicleName::Id), desired_distance_m })
                .collect(),
        }
    }

    #[test]
    fn samples_belong_to_the_last_leg_started() {
        let legs = [leg(0, 0.0, 2.0, &[]), leg(1, 2.0, 5.0, &[]), leg(2, 5.0, 5.0, &[])];
        assert_eq!(leg_at(&legs, -1.0), 0);
        assert_eq!(leg_at(&legs, 1.999), 0);
        assert_eq!(leg_at(&legs, 2.0), 1);
        assert_eq!(leg_at(&legs, 4.0), 1);
        assert_eq!(leg_at(&legs, 7.0), 2);
        let t_s = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(sample_ranges(&legs, &t_s), vec![0..2, 2..5, 5..7]);
        assert_eq!(sample_ranges(&legs[..1], &t_s), vec![0..7]);
    }

    #[test]
    fn the_pair_union_keeps_first_appearances() {
        let legs =
            [leg(0, 0.0, 1.0, &[([1, 2], 2.0), ([1, 3], 3.0)]), leg(1, 1.0, 2.0, &[([1, 3], 1.0), ([2, 3], 1.0)])];
        assert_eq!(
            pair_union(&legs),
            vec![[1, 2], [1, 3], [2, 3]].into_iter().map(|p| p.map(VehicleName::Id)).collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_summary_without_legs_is_one_leg_from_t2_with_its_pairs() {
        let summary: Summary = serde_json::from_str(
            r#"{"t2_s": 3.0, "settings": {"duration_s": 12.0}, "shape_error_max_m": 0.004,
                "pairs": [{"pair": [1, 2], "desired_distance_m": 2.0}]}"#,
        )
        .unwrap();
        let legs = summary.leg_list();
        assert_eq!(legs.len(), 1);
        assert_eq!((legs[0].t_start_s, legs[0].shape_from_s, legs[0].t_end_s), (0.0, 3.0, 12.0));
        assert_eq!(legs[0].shape_error_max_m, Some(0.004));
        assert_eq!(legs[0].pairs, summary.pairs);
    }
}
