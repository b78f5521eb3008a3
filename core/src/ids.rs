//! Choosing marker IDs that are far apart, and measuring how far apart a
//! deployment's IDs are.
//!
//! The pattern carries no error detection of its own: one misread cell gives
//! another valid ID. A deployment protects itself by using only IDs whose
//! cell grids differ in many cells, in every rotation (a misread corner can
//! also turn the grid).

use crate::error::{Error, Result};
use crate::marker::{CellGrid, MAX_GRID, MIN_GRID, id_bits};

/// Distance of two marker grids: the fewest cells that must be misread to
/// take one for the other in any of the four rotations.
pub fn grid_distance(a: &CellGrid, b: &CellGrid) -> u32 {
    (0..4u8)
        .map(|k| a.hamming(&b.rotated_cw(k)))
        .min()
        .unwrap_or(u32::MAX)
}

/// The closest pair of a set of IDs of one grid size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClosestPair {
    /// First ID of the pair.
    pub a: u64,
    /// Second ID of the pair.
    pub b: u64,
    /// Their [`grid_distance`].
    pub distance: u32,
}

/// The pair of `ids` (grid `n`) at the smallest distance, by brute force;
/// `None` with fewer than two IDs.
pub fn closest_pair(n: u32, ids: &[u64]) -> Result<Option<ClosestPair>> {
    let grids = ids
        .iter()
        .map(|&id| CellGrid::encode(n, id))
        .collect::<Result<Vec<_>>>()?;
    let mut best: Option<ClosestPair> = None;
    for i in 0..grids.len() {
        for j in i + 1..grids.len() {
            let distance = grid_distance(&grids[i], &grids[j]);
            if best.is_none_or(|b| distance < b.distance) {
                best = Some(ClosestPair {
                    a: ids[i],
                    b: ids[j],
                    distance,
                });
            }
        }
    }
    Ok(best)
}

/// Picks up to `count` IDs of grid `n` whose grids are pairwise at least
/// `min_distance` apart, by a greedy scan of the IDs in increasing order (a
/// lexicographic code). Returns fewer than `count` when the grid cannot hold
/// that many at the requested distance (for `n = 4` and distance 3 the
/// coding bound is 256: no search can do better than A(12, 3) = 256).
///
/// `max_scan` bounds the number of candidates tried, so large grids (up to
/// 2^60 IDs) answer quickly.
pub fn choose_far_apart(
    n: u32,
    count: usize,
    min_distance: u32,
    max_scan: u64,
) -> Result<Vec<u64>> {
    if !(MIN_GRID..=MAX_GRID).contains(&n) {
        return Err(Error::UnsupportedGrid(n));
    }
    let total = 1u64 << id_bits(n);
    let mut chosen: Vec<(u64, CellGrid)> = Vec::with_capacity(count);
    for id in 0..total.min(max_scan) {
        if chosen.len() >= count {
            break;
        }
        let g = CellGrid::encode(n, id)?;
        if chosen
            .iter()
            .all(|(_, c)| grid_distance(c, &g) >= min_distance)
        {
            chosen.push((id, g));
        }
    }
    Ok(chosen.into_iter().map(|(id, _)| id).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_counts_rotations() {
        let a = CellGrid::encode(4, 0).unwrap();
        let b = CellGrid::encode(4, 1).unwrap();
        assert_eq!(grid_distance(&a, &b), 1);
        assert_eq!(grid_distance(&a, &a), 0);
        // A grid is never closer to itself turned than 2 (the corners move).
        let g = CellGrid::encode(4, 0b1010_0101_1100).unwrap();
        for k in 1..4 {
            assert!(g.hamming(&g.rotated_cw(k)) >= 2);
        }
    }

    #[test]
    fn chosen_sets_keep_their_distance_by_brute_force() {
        for (n, count, d) in [(4, 200, 3), (4, 40, 5), (5, 300, 4), (3, 10, 2)] {
            let ids = choose_far_apart(n, count, d, u64::MAX).unwrap();
            assert!(!ids.is_empty());
            let grids: Vec<_> = ids
                .iter()
                .map(|&i| CellGrid::encode(n, i).unwrap())
                .collect();
            for i in 0..grids.len() {
                for j in 0..i {
                    for k in 0..4 {
                        assert!(
                            grids[i].hamming(&grids[j].rotated_cw(k)) >= d,
                            "ids {} and {} too close",
                            ids[i],
                            ids[j]
                        );
                    }
                }
            }
            let pair = closest_pair(n, &ids).unwrap().unwrap();
            assert!(pair.distance >= d);
        }
    }

    #[test]
    fn grid_4_cannot_hold_300_at_distance_3() {
        let ids = choose_far_apart(4, 300, 3, u64::MAX).unwrap();
        assert!(ids.len() <= 256, "beats the coding bound: {}", ids.len());
        assert!(ids.len() >= 100, "greedy found only {}", ids.len());
    }

    #[test]
    fn closest_pair_finds_the_worst() {
        let pair = closest_pair(4, &[0, 4095, 1]).unwrap().unwrap();
        assert_eq!((pair.a, pair.b, pair.distance), (0, 1, 1));
        assert_eq!(closest_pair(4, &[5]).unwrap(), None);
        assert!(closest_pair(4, &[5000]).is_err());
    }
}
