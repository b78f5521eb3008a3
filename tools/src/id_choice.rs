//! Choosing a deployment's marker IDs far apart, explaining a shortfall, and
//! checking how far apart the IDs of a map are — over `retroloc_core::ids`.

use retroloc_core::BuildingMap;
use retroloc_core::ids::choose_far_apart;
pub use retroloc_core::ids::{DEFAULT_MIN_DISTANCE, GridReport};
use retroloc_core::marker::{MAX_GRID, id_bits};

use crate::error::ToolError;

/// A set of IDs chosen far apart, and what was asked for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Choice {
    /// Grid size N.
    pub grid: u32,
    /// Requested least distance between any two IDs, in cells.
    pub min_distance: u32,
    /// Requested number of IDs.
    pub requested: usize,
    /// The IDs found, in increasing order.
    pub ids: Vec<u64>,
    /// How many candidate IDs were tried at most.
    pub max_scan: u64,
}

/// An upper bound on how many IDs a grid can hold at a distance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bound {
    /// No set of IDs can be larger.
    pub max_ids: u128,
    /// Whether the bound is the exact best size A(n, d) (else the
    /// sphere-packing bound, which may not be reached).
    pub exact: bool,
}

/// Chooses up to `count` IDs of grid `grid` pairwise at least
/// `min_distance` cells apart in every rotation, trying at most `max_scan`
/// candidates (see `retroloc_core::ids::choose_far_apart`).
pub fn choose(
    grid: u32,
    count: usize,
    min_distance: u32,
    max_scan: u64,
) -> Result<Choice, ToolError> {
    let ids = choose_far_apart(grid, count, min_distance, max_scan)?;
    Ok(Choice {
        grid,
        min_distance,
        requested: count,
        ids,
        max_scan,
    })
}

fn binomial(n: u32, k: u32) -> u128 {
    (0..k).fold(1u128, |acc, i| acc * u128::from(n - i) / u128::from(i + 1))
}

/// An upper bound on the number of IDs of grid `grid` at distance
/// `min_distance`: a far-apart set is a binary code of length `N*N - 4` (the
/// data cells; equal corner cells add nothing in the upright comparison), so
/// the coding bounds apply. Exact values where they are known, else the
/// sphere-packing bound.
pub fn bound(grid: u32, min_distance: u32) -> Bound {
    let n = id_bits(grid);
    match (n, min_distance) {
        (12, 3) => {
            return Bound {
                max_ids: 256,
                exact: true,
            };
        }
        (12, 4) => {
            return Bound {
                max_ids: 144,
                exact: true,
            };
        }
        _ => {}
    }
    if min_distance <= 1 {
        return Bound {
            max_ids: 1u128 << n,
            exact: true,
        };
    }
    if min_distance > n {
        return Bound {
            max_ids: 1,
            exact: true,
        };
    }
    // A(n, d) = A(n - 1, d - 1) for even d; the odd form has the tighter bound.
    let (n, d) = if min_distance % 2 == 0 {
        (n - 1, min_distance - 1)
    } else {
        (n, min_distance)
    };
    let t = (d - 1) / 2;
    let ball: u128 = (0..=t).map(|i| binomial(n, i)).sum();
    Bound {
        max_ids: (1u128 << n) / ball,
        exact: false,
    }
}

impl Choice {
    /// Whether fewer IDs were found than requested.
    pub fn is_short(&self) -> bool {
        self.ids.len() < self.requested
    }

    /// One line saying why fewer IDs were found than requested, and what to
    /// do about it.
    pub fn shortfall(&self) -> String {
        let found = self.ids.len();
        let (g, d) = (self.grid, self.min_distance);
        let total = 1u64 << id_bits(g);
        let b = bound(g, d);
        let why = if self.max_scan < total {
            format!(
                "the scan stopped after the first {} of {total} IDs (raise --max-scan to scan further)",
                self.max_scan
            )
        } else if b.exact {
            format!(
                "a {g}x{g} grid cannot hold more than {} IDs at distance {d} (the coding bound A({}, {d}) = {})",
                b.max_ids,
                id_bits(g),
                b.max_ids
            )
        } else if b.max_ids < self.requested as u128 {
            format!(
                "a {g}x{g} grid cannot hold more than {} IDs at distance {d} (sphere-packing bound)",
                b.max_ids
            )
        } else {
            format!(
                "the greedy scan found no more (no set can exceed {}, the sphere-packing bound, \
                 which may not be reached)",
                b.max_ids
            )
        };
        let larger = if g < MAX_GRID {
            format!(" or a larger grid (--grid {})", g + 1)
        } else {
            String::new()
        };
        let smaller = if d > 1 {
            format!(", a smaller distance (--min-distance {})", d - 1)
        } else {
            String::new()
        };
        format!(
            "found only {found} IDs of grid {g} at least {d} cells apart, {} requested: {why}; \
             ask for fewer IDs (--count {found}){smaller}{larger}, \
             or pass --best-effort to take the {found} found",
            self.requested
        )
    }
}

/// Per grid size of the map (markers of every type with that grid can be
/// taken for each other), its IDs and their closest pair, by grid size
/// (`retroloc_core::ids::check_map`, which the server's map warnings use
/// too).
pub fn check_map(map: &BuildingMap) -> Result<Vec<GridReport>, ToolError> {
    Ok(retroloc_core::ids::check_map(map)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_match_known_codes() {
        assert_eq!(
            bound(4, 3),
            Bound {
                max_ids: 256,
                exact: true
            }
        );
        // Hamming bound of length 21, d = 3: 2^21 / 22.
        assert_eq!(bound(5, 3).max_ids, (1 << 21) / 22);
        // Even d uses the shortened code: A(5, 4) = A(4, 3) <= 16 / 5.
        assert_eq!(bound(3, 4).max_ids, 3);
        assert_eq!(bound(3, 1).max_ids, 32);
        assert_eq!(bound(3, 6).max_ids, 1);
    }

    #[test]
    fn shortfall_says_what_to_do() {
        let c = choose(4, 300, 3, u64::MAX).unwrap();
        assert!(c.is_short());
        let msg = c.shortfall();
        assert!(msg.contains("cannot hold more than 256"), "{msg}");
        assert!(
            msg.contains("--min-distance 2") && msg.contains("--grid 5"),
            "{msg}"
        );
        let c = choose(8, 50, 3, 10).unwrap();
        assert!(
            c.shortfall().contains("raise --max-scan"),
            "{}",
            c.shortfall()
        );
    }
}
