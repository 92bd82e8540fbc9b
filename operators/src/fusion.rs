//! Multi-view fusion: a point that several scans' cameras see takes its value from one
//! chosen view — the most head-on one, or the median one (robust to a view that is wrong,
//! e.g. a missed occlusion or a reflection in one image).
//!
//! ```
//! use thermoflow_operators::fusion::{choose, Fusion, View};
//! let views = [
//!     View { cos_incidence: Some(0.3), distance_m: 2.0, key: 20.0 },
//!     View { cos_incidence: Some(0.9), distance_m: 4.0, key: 21.0 },
//!     View { cos_incidence: Some(0.7), distance_m: 3.0, key: 35.0 },
//! ];
//! assert_eq!(choose(&views, Fusion::Best), Some(1));   // most head-on
//! assert_eq!(choose(&views, Fusion::Median), Some(1)); // key 21 is the median of 20, 21, 35
//! ```

/// How a point's value is chosen among the views that see it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum Fusion {
    /// Each scan keeps its own camera's sample.
    #[default]
    Off,
    /// The view that sees the surface most head-on (largest cosine of the incidence angle);
    /// the nearest camera when the point has no surface normal.
    Best,
    /// The view whose key (raw count, luminance) is the median; the lower of the two middle
    /// ones for an even count, so the value is one view's, consistent in all its columns.
    Median,
}

/// One camera's view of a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Cosine between the surface normal and the ray to the camera, when known.
    pub cos_incidence: Option<f64>,
    /// Camera centre → point, metres.
    pub distance_m: f64,
    /// The value ranked by [`Fusion::Median`].
    pub key: f64,
}

/// Views ranked without an allocation.
const SMALL: usize = 64;

/// Views ranked by counting (every pair compared, without a branch) rather than by selection.
const FEW: usize = 12;

/// Index of the chosen view in `views` (None when empty or fusion is off and there is no
/// first view).
pub fn choose(views: &[View], mode: Fusion) -> Option<usize> {
    if views.is_empty() {
        return None;
    }
    match mode {
        Fusion::Off => Some(0),
        Fusion::Best => {
            let with_normal = views.iter().any(|v| v.cos_incidence.is_some());
            let score = |v: &View| if with_normal { -v.cos_incidence.unwrap_or(-1.0) } else { v.distance_m };
            (0..views.len()).min_by(|&a, &b| score(&views[a]).total_cmp(&score(&views[b])).then(a.cmp(&b)))
        }
        Fusion::Median => {
            // The view at rank (n − 1) / 2 by (key, index): a total order, so the rank alone
            // decides. Few views (the usual case) are ranked on the stack.
            let by = |a: usize, b: usize| views[a].key.total_cmp(&views[b].key).then(a.cmp(&b));
            let rank = (views.len() - 1) / 2;
            if views.len() <= FEW {
                // Each view's rank counted against all the others, without a branch on the keys
                // (which follow no pattern a predictor learns): the view of rank `rank`.
                let n = views.len();
                return (0..n).find(|&k| (0..n).map(|j| usize::from(by(j, k) == std::cmp::Ordering::Less)).sum::<usize>() == rank);
            }
            if views.len() <= SMALL {
                let mut order = [0u8; SMALL];
                for (k, o) in order.iter_mut().enumerate().take(views.len()) {
                    *o = k as u8;
                }
                let order = &mut order[..views.len()];
                order.select_nth_unstable_by(rank, |&a, &b| by(a as usize, b as usize));
                return Some(order[rank] as usize);
            }
            let mut order: Vec<usize> = (0..views.len()).collect();
            order.select_nth_unstable_by(rank, |&a, &b| by(a, b));
            Some(order[rank])
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn best_falls_back_to_the_nearest_camera() {
        let v = |d: f64| View { cos_incidence: None, distance_m: d, key: 0.0 };
        assert_eq!(choose(&[v(3.0), v(1.5), v(2.0)], Fusion::Best), Some(1));
        assert_eq!(choose(&[], Fusion::Best), None);
        assert_eq!(choose(&[v(3.0), v(1.5)], Fusion::Off), Some(0));
    }

    proptest! {
        /// The median is the view at rank (n − 1) / 2 of a stable sort by key, ties and all
        /// (few views ranked on the stack, many in a vector).
        #[test]
        fn median_is_the_middle_of_the_stable_order(keys in proptest::collection::vec(prop_oneof![0.0f64..4.0, Just(1.0), Just(f64::NAN)], 1..150)) {
            let views: Vec<View> = keys.iter().map(|&k| View { cos_incidence: None, distance_m: 1.0, key: k }).collect();
            let mut order: Vec<usize> = (0..views.len()).collect();
            order.sort_by(|&a, &b| views[a].key.total_cmp(&views[b].key));
            prop_assert_eq!(choose(&views, Fusion::Median), Some(order[(views.len() - 1) / 2]));
        }

        /// The same for the few views ranked by counting, where ties are likelier.
        #[test]
        fn median_of_few_is_the_middle_of_the_stable_order(keys in proptest::collection::vec(prop_oneof![0.0f64..4.0, Just(1.0), Just(2.0), Just(f64::NAN), Just(-0.0), Just(0.0)], 1..16)) {
            let views: Vec<View> = keys.iter().map(|&k| View { cos_incidence: None, distance_m: 1.0, key: k }).collect();
            let mut order: Vec<usize> = (0..views.len()).collect();
            order.sort_by(|&a, &b| views[a].key.total_cmp(&views[b].key));
            prop_assert_eq!(choose(&views, Fusion::Median), Some(order[(views.len() - 1) / 2]));
        }

        /// Fewer than half the views wrong (any values): the median view is a right one.
        #[test]
        fn median_survives_a_minority_of_wrong_views(
            good in proptest::collection::vec(19.0f64..21.0, 3..12),
            bad in proptest::collection::vec(-50.0f64..150.0, 0..12),
        ) {
            let bad = &bad[..bad.len().min((good.len() - 1) / 2)];
            let views: Vec<View> = good.iter().chain(bad).map(|&k| View { cos_incidence: None, distance_m: 1.0, key: k }).collect();
            let i = choose(&views, Fusion::Median).unwrap();
            let (lo, hi) = good.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &k| (a.min(k), b.max(k)));
            prop_assert!(views[i].key >= lo && views[i].key <= hi);
        }
    }
}
