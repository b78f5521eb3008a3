//! Choosing marker IDs that are far apart, and measuring how far apart a
//! deployment's IDs are.
//!
//! The pattern carries no error detection of its own: one misread cell gives
//! another valid ID. A deployment protects itself by using only IDs whose
//! cell grids differ in many cells, in every rotation (a misread corner can
//! also turn the grid).
//!
//! [`check_map`] and [`close_pairs`] measure a map's IDs: `retroloc ids
//! --check` prints the closest pair of each grid size, and the server's
//! map warnings list every pair closer than a chosen distance.

use std::collections::BTreeMap;

use crate::error::{Error, Result};
use crate::map::BuildingMap;
use crate::marker::{CellGrid, MAX_GRID, MIN_GRID, id_bits};

/// The least distance a deployment's IDs should keep (`retroloc ids
/// --min-distance`, and the server's map warnings, default to it): fewer
/// than three misread cells then never turn one of the map's markers into
/// another (they read as an ID the map does not hold).
pub const DEFAULT_MIN_DISTANCE: u32 = 3;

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

/// The grids of `ids` (grid `n`) in their four rotations, so that a pair's
/// [`grid_distance`] is four XORs.
fn rotations(n: u32, ids: &[u64]) -> Result<Vec<(CellGrid, [CellGrid; 4])>> {
    ids.iter()
        .map(|&id| {
            let g = CellGrid::encode(n, id)?;
            Ok((g, [0, 1, 2, 3].map(|k| g.rotated_cw(k))))
        })
        .collect()
}

/// Every pair `i < j` of `ids` (grid `n`) with its distance, in order.
fn pairs(n: u32, ids: &[u64], mut each: impl FnMut(ClosestPair)) -> Result<()> {
    let grids = rotations(n, ids)?;
    for i in 0..grids.len() {
        for j in i + 1..grids.len() {
            let a = &grids[i].0;
            let distance = grids[j].1.iter().map(|b| a.hamming(b)).min().unwrap_or(0);
            each(ClosestPair {
                a: ids[i],
                b: ids[j],
                distance,
            });
        }
    }
    Ok(())
}

/// The pair of `ids` (grid `n`) at the smallest distance, by brute force;
/// `None` with fewer than two IDs.
pub fn closest_pair(n: u32, ids: &[u64]) -> Result<Option<ClosestPair>> {
    let mut best: Option<ClosestPair> = None;
    pairs(n, ids, |p| {
        if best.is_none_or(|b| p.distance < b.distance) {
            best = Some(p);
        }
    })?;
    Ok(best)
}

/// The pairs of a set of IDs closer than a distance ([`close_pairs`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClosePairs {
    /// The closest pairs, closest first (then in the order of the IDs), at
    /// most as many as asked for.
    pub pairs: Vec<ClosestPair>,
    /// How many pairs are closer than the distance (more than listed when
    /// the list was cut).
    pub total: usize,
}

/// The pairs of `ids` (grid `n`) closer than `min_distance`, closest first
/// (then in the order of `ids`), by brute force: at most `max_listed` of
/// them are kept (so a large map asked for a large distance lists its
/// worst pairs, not millions), and all are counted.
pub fn close_pairs(
    n: u32,
    ids: &[u64],
    min_distance: u32,
    max_listed: usize,
) -> Result<ClosePairs> {
    let mut pairs = Vec::new();
    let mut total = 0;
    let keep = |pairs: &mut Vec<ClosestPair>| {
        // Stable: ties keep the order they were found in.
        pairs.sort_by_key(|p| p.distance);
        pairs.truncate(max_listed);
    };
    self::pairs(n, ids, |p| {
        if p.distance < min_distance {
            total += 1;
            pairs.push(p);
            if pairs.len() >= max_listed.saturating_mul(2).max(1024) {
                keep(&mut pairs);
            }
        }
    })?;
    keep(&mut pairs);
    Ok(ClosePairs { pairs, total })
}

/// The IDs of one grid size in a map and their closest pair.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GridReport {
    /// Grid size N.
    pub grid: u32,
    /// The map's IDs of that grid, increasing.
    pub ids: Vec<u64>,
    /// The two closest IDs; `None` with fewer than two.
    pub closest: Option<ClosestPair>,
}

/// Per grid size of the map (markers of every type with that grid can be
/// taken for each other), its IDs and their closest pair, by grid size.
pub fn check_map(map: &BuildingMap) -> Result<Vec<GridReport>> {
    let mut by_grid: BTreeMap<u32, Vec<u64>> = BTreeMap::new();
    for m in &map.markers {
        by_grid.entry(map.shape(m).grid).or_default().push(m.id);
    }
    by_grid
        .into_iter()
        .map(|(grid, mut ids)| {
            ids.sort_unstable();
            let closest = closest_pair(grid, &ids)?;
            Ok(GridReport { grid, ids, closest })
        })
        .collect()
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

    #[test]
    fn close_pairs_are_every_pair_below_the_distance_closest_first() {
        let ids = [0, 4095, 1, 3];
        let close = close_pairs(4, &ids, 2, 100).unwrap();
        // 0-1 and 1-3 differ in one cell; 0-3 in two.
        assert_eq!(
            close
                .pairs
                .iter()
                .map(|p| (p.a, p.b, p.distance))
                .collect::<Vec<_>>(),
            [(0, 1, 1), (1, 3, 1)]
        );
        assert_eq!(close.total, 2);
        let all = close_pairs(4, &ids, u32::MAX, 100).unwrap().pairs;
        assert_eq!(all.len(), 6);
        assert!(all.windows(2).all(|w| w[0].distance <= w[1].distance));
        // The slow distance agrees with the precomputed rotations.
        for p in &all {
            let (a, b) = (
                CellGrid::encode(4, p.a).unwrap(),
                CellGrid::encode(4, p.b).unwrap(),
            );
            assert_eq!(p.distance, grid_distance(&a, &b));
        }
        assert!(close_pairs(4, &[5000, 1], 3, 10).is_err());
        // A cut list keeps the closest pairs and counts them all.
        let many: Vec<u64> = (0..200).collect();
        let whole = close_pairs(4, &many, 13, usize::MAX).unwrap();
        assert_eq!(whole.total, 200 * 199 / 2);
        let cut = close_pairs(4, &many, 13, 50).unwrap();
        assert_eq!(cut.total, whole.total);
        assert_eq!(cut.pairs, whole.pairs[..50]);
    }
}
