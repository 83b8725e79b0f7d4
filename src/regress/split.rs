//! Training/validation splits.
//!
//! The paper validates on a random third of the frames. For 25 Hz video that leaks: the frame
//! before and after a validation frame are in training and nearly identical. The blocked split
//! holds out whole contiguous stretches of time instead, with a guard band dropped from
//! training on both sides of each held-out stretch.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Row indices of the two parts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Split {
    pub train: Vec<usize>,
    pub validation: Vec<usize>,
}

/// Random split: `validation_fraction` of the rows (rounded) held out, chosen with `seed`.
pub fn random_split(n: usize, validation_fraction: f64, seed: u64) -> Split {
    let mut idx: Vec<usize> = (0..n).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    idx.shuffle(&mut rng);
    let n_val = ((n as f64) * validation_fraction).round() as usize;
    let mut validation = idx[..n_val].to_vec();
    let mut train = idx[n_val..].to_vec();
    validation.sort_unstable();
    train.sort_unstable();
    Split { train, validation }
}

/// Blocked split over capture times `t` (s): the time-ordered rows are cut into `blocks`
/// contiguous blocks of equal row count; every `every`-th block (the last of each group of
/// `every`) is held out; training rows closer than `guard_s` seconds to a held-out row's time
/// span are dropped.
pub fn blocked_split(t: &[f64], blocks: usize, every: usize, guard_s: f64) -> Split {
    let n = t.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| t[a].total_cmp(&t[b]).then(a.cmp(&b)));
    let blocks = blocks.max(1).min(n.max(1));
    let every = every.max(2);
    let mut held = vec![false; n];
    let mut spans: Vec<(f64, f64)> = Vec::new();
    for b in 0..blocks {
        if b % every != every - 1 {
            continue;
        }
        let (lo, hi) = (b * n / blocks, (b + 1) * n / blocks);
        if lo >= hi {
            continue;
        }
        for &i in &order[lo..hi] {
            held[i] = true;
        }
        spans.push((t[order[lo]], t[order[hi - 1]]));
    }
    // On a short recording a full guard would eat most of the training rows: it is halved
    // until at least half of the rows not held out remain (and dropped after a few halvings).
    let free = held.iter().filter(|h| !**h).count();
    let mut guard = guard_s.max(0.0);
    loop {
        let near = |x: f64| spans.iter().any(|&(a, b)| x >= a - guard && x <= b + guard);
        let mut train = Vec::new();
        let mut validation = Vec::new();
        for i in 0..n {
            if held[i] {
                validation.push(i);
            } else if !near(t[i]) {
                train.push(i);
            }
        }
        if guard == 0.0 || 2 * train.len() >= free {
            return Split { train, validation };
        }
        guard = if guard < guard_s / 8.0 {
            0.0
        } else {
            guard / 2.0
        };
    }
}

/// Fold `fold` of `folds` contiguous time folds held out (rows in time order, equal counts),
/// training rows closer than `guard_s` to it dropped.
pub fn fold_split(t: &[f64], folds: usize, fold: usize, guard_s: f64) -> Split {
    let n = t.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| t[a].total_cmp(&t[b]).then(a.cmp(&b)));
    let folds = folds.max(1);
    let (lo, hi) = (fold * n / folds, (fold + 1) * n / folds);
    let mut held = vec![false; n];
    for &i in &order[lo..hi] {
        held[i] = true;
    }
    let span = if lo < hi {
        (t[order[lo]], t[order[hi - 1]])
    } else {
        (f64::NAN, f64::NAN)
    };
    let mut split = Split {
        train: Vec::new(),
        validation: Vec::new(),
    };
    for i in 0..n {
        if held[i] {
            split.validation.push(i);
        } else if !(t[i] >= span.0 - guard_s && t[i] <= span.1 + guard_s) {
            split.train.push(i);
        }
    }
    split
}

/// `(rows, labels)` picked by `idx`.
pub fn pick<T: Copy>(v: &[T], idx: &[usize]) -> Vec<T> {
    idx.iter().map(|&i| v[i]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_split_is_a_seeded_partition() {
        let s = random_split(300, 1.0 / 3.0, 4);
        assert_eq!(s.validation.len(), 100);
        assert_eq!(s.train.len(), 200);
        let mut all: Vec<usize> = s.train.iter().chain(&s.validation).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..300).collect::<Vec<_>>());
        assert_eq!(s, random_split(300, 1.0 / 3.0, 4));
        assert_ne!(s, random_split(300, 1.0 / 3.0, 5));
    }

    #[test]
    fn blocked_split_holds_out_contiguous_time_with_guard() {
        // 90 rows at 1 Hz, 9 blocks of 10: blocks 2, 5, 8 held out.
        let t: Vec<f64> = (0..90).map(f64::from).collect();
        let s = blocked_split(&t, 9, 3, 2.0);
        assert_eq!(
            s.validation,
            (20..30).chain(50..60).chain(80..90).collect::<Vec<_>>()
        );
        // Guard of 2 s drops 18, 19, 30, 31, 48, 49, 60, 61, 78, 79.
        for dropped in [18, 19, 30, 31, 48, 49, 60, 61, 78, 79] {
            assert!(!s.train.contains(&dropped), "{dropped}");
        }
        assert!(s.train.contains(&17) && s.train.contains(&32));
        assert_eq!(s.train.len(), 60 - 10);
    }

    #[test]
    fn blocked_split_follows_time_not_row_order() {
        let t = vec![5.0, 1.0, 4.0, 0.0, 3.0, 2.0];
        let s = blocked_split(&t, 3, 3, 0.0);
        // Time-ordered rows: 3,1,5,4,2,0 → last block (t 4, 5) = rows 2 and 0.
        assert_eq!(s.validation, vec![0, 2]);
    }
}
