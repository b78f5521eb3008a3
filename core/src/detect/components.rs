//! Connected components (8-connectivity) of the foreground runs, by
//! union-find over runs, with the statistics the quad stage needs.

use super::threshold::Run;

/// One connected component of foreground pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Component {
    /// Foreground pixel count.
    pub pixels: u32,
    /// Bounding box, inclusive: min x, min y, max x, max y.
    pub bbox: [u16; 4],
    /// Indices into the run list of this component's runs, in row order.
    pub runs: Vec<u32>,
}

impl Component {
    /// Bounding box width in pixels.
    pub fn width(&self) -> u32 {
        u32::from(self.bbox[2] - self.bbox[0]) + 1
    }

    /// Bounding box height in pixels.
    pub fn height(&self) -> u32 {
        u32::from(self.bbox[3] - self.bbox[1]) + 1
    }
}

/// Scratch space of the component stage, reused across frames.
#[derive(Debug, Default)]
pub struct ComponentScratch {
    parent: Vec<u32>,
    slot: Vec<u32>,
    /// Per run: the slot of its component.
    run_slot: Vec<u32>,
    /// Per slot: pixel count (then the component's index) and bounding box.
    stats: Vec<(u32, [u16; 4])>,
    /// Components found by the last call, large enough to be candidates.
    pub components: Vec<Component>,
    /// Run lists of earlier calls' components, emptied, for reuse (no
    /// allocation per candidate per frame).
    spare_runs: Vec<Vec<u32>>,
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize];
        i = p;
    }
    i
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

impl ComponentScratch {
    /// Labels the runs and keeps the components whose bounding box is at
    /// least `min_side` pixels on both sides. Runs up to `gap` pixels apart
    /// (across, down or diagonally) join, so a faint ring the threshold
    /// broke into pieces stays one candidate; 0 is plain 8-connectivity.
    pub fn label(&mut self, runs: &[Run], row_start: &[u32], min_side: u32, gap: u16) {
        self.join_runs(runs, row_start, gap);
        self.root_stats(runs);
        self.gather(min_side);
    }

    /// Union-find over the runs: each run joined with those of its own row
    /// and of the rows above that lie within `gap` pixels of it.
    fn join_runs(&mut self, runs: &[Run], row_start: &[u32], gap: u16) {
        let n = runs.len();
        self.parent.clear();
        self.parent.extend(0..n as u32);
        let rows = row_start.len().saturating_sub(1);
        let g = u32::from(gap);
        for y in 0..rows {
            let (cur_a, cur_b) = (row_start[y] as usize, row_start[y + 1] as usize);
            // Runs of one row closer than the gap (the runs of a row are
            // maximal, so without a gap they never touch).
            if gap > 0 {
                for i in cur_a + 1..cur_b {
                    if u32::from(runs[i].x0) <= u32::from(runs[i - 1].x1) + 1 + g {
                        union(&mut self.parent, i as u32, (i - 1) as u32);
                    }
                }
            }
            // Runs of the rows above, up to `gap` rows between.
            for k in 1..=(1 + gap as usize).min(y) {
                let (prev_a, prev_b) = (row_start[y - k] as usize, row_start[y - k + 1] as usize);
                let prev = &runs[prev_a..prev_b];
                let mut j = 0;
                for (i, r) in runs[cur_a..cur_b].iter().enumerate() {
                    let (from, to) = (u32::from(r.x0), u32::from(r.x1) + 1 + g);
                    // Skip runs of that row that end left of this one.
                    while j < prev.len() && u32::from(prev[j].x1) + 1 + g < from {
                        j += 1;
                    }
                    let mut q = j;
                    while q < prev.len() && u32::from(prev[q].x0) <= to {
                        union(&mut self.parent, (cur_a + i) as u32, (prev_a + q) as u32);
                        q += 1;
                    }
                }
            }
        }
    }

    /// Per root, in order of first appearance: pixel count and bounding
    /// box (`stats`), and each run's slot in them (`run_slot`).
    fn root_stats(&mut self, runs: &[Run]) {
        let n = runs.len();
        // Only the candidates large enough then gather their runs, so
        // the many specks of noise allocate nothing.
        self.slot.clear();
        self.slot.resize(n, u32::MAX);
        self.stats.clear();
        self.run_slot.clear();
        // A run's parent never has a greater index (a union links the
        // greater root under the lesser), so one pass in index order
        // flattens every run onto its root: its parent's is final already.
        for i in 0..n {
            let p = self.parent[i] as usize;
            self.parent[i] = self.parent[p];
        }
        for (&r, &root) in runs.iter().zip(&self.parent) {
            let root = root as usize;
            let s = match self.slot[root] {
                u32::MAX => {
                    self.slot[root] = self.stats.len() as u32;
                    self.stats.push((0, [r.x0, r.y, r.x1, r.y]));
                    self.slot[root]
                }
                s => s,
            };
            self.run_slot.push(s);
            let (pixels, bbox) = &mut self.stats[s as usize];
            *pixels += u32::from(r.x1 - r.x0) + 1;
            bbox[0] = bbox[0].min(r.x0);
            bbox[1] = bbox[1].min(r.y);
            bbox[2] = bbox[2].max(r.x1);
            bbox[3] = bbox[3].max(r.y);
        }
    }

    /// The components large enough (at least `min_side` pixels on both
    /// sides), each with its runs, their run lists reused from the last
    /// call's.
    fn gather(&mut self, min_side: u32) {
        // Slot -> index of its component, or u32::MAX if too small.
        for mut c in self.components.drain(..) {
            c.runs.clear();
            self.spare_runs.push(c.runs);
        }
        for (pixels, bbox) in &mut self.stats {
            let mut c = Component {
                pixels: *pixels,
                bbox: *bbox,
                runs: Vec::new(),
            };
            if c.width() >= min_side && c.height() >= min_side {
                *pixels = self.components.len() as u32;
                c.runs = self.spare_runs.pop().unwrap_or_default();
                self.components.push(c);
            } else {
                *pixels = u32::MAX;
            }
        }
        for (i, &s) in self.run_slot.iter().enumerate() {
            let k = self.stats[s as usize].0;
            if k != u32::MAX {
                self.components[k as usize].runs.push(i as u32);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runs_of(rows: &[&str]) -> (Vec<Run>, Vec<u32>) {
        let mut runs = Vec::new();
        let mut starts = Vec::new();
        for (y, row) in rows.iter().enumerate() {
            starts.push(runs.len() as u32);
            let b = row.as_bytes();
            let mut x = 0;
            while x < b.len() {
                if b[x] == b'#' {
                    let x0 = x;
                    while x < b.len() && b[x] == b'#' {
                        x += 1;
                    }
                    runs.push(Run {
                        y: y as u16,
                        x0: x0 as u16,
                        x1: (x - 1) as u16,
                    });
                } else {
                    x += 1;
                }
            }
        }
        starts.push(runs.len() as u32);
        (runs, starts)
    }

    #[test]
    fn ring_and_inner_blob_are_separate_diagonals_join() {
        let (runs, starts) = runs_of(&[
            "#######....",
            "#.....#....",
            "#..#..#...#",
            "#.....#..#.",
            "#######.#..",
        ]);
        let mut s = ComponentScratch::default();
        s.label(&runs, &starts, 1, 0);
        let mut sizes: Vec<u32> = s.components.iter().map(|c| c.pixels).collect();
        sizes.sort();
        assert_eq!(sizes, vec![1, 3, 20]);
        let ring = s.components.iter().find(|c| c.pixels == 20).unwrap();
        assert_eq!(ring.bbox, [0, 0, 6, 4]);
        s.label(&runs, &starts, 3, 0);
        assert_eq!(s.components.len(), 2);
    }

    #[test]
    fn a_gap_joins_pieces_of_a_broken_ring() {
        // A ring broken across (one pixel) and down (one empty row).
        let (runs, starts) = runs_of(&[
            "###.###", "#.....#", ".......", "#.....#", "#######", ".......",
        ]);
        let mut s = ComponentScratch::default();
        s.label(&runs, &starts, 1, 0);
        assert_eq!(s.components.len(), 3);
        s.label(&runs, &starts, 1, 1);
        assert_eq!(s.components.len(), 1);
        assert_eq!(s.components[0].pixels, 17);
        assert_eq!(s.components[0].bbox, [0, 0, 6, 4]);
        // Two pixels apart stay apart with a gap of one.
        let (runs, starts) = runs_of(&["##..##"]);
        s.label(&runs, &starts, 1, 1);
        assert_eq!(s.components.len(), 2);
    }

    #[test]
    fn components_are_those_of_a_flood_fill() {
        // Random masks: every component (8-connected, found by a flood fill
        // over pixels) in order of its first pixel, with its size and box.
        let mut seed = 3u64;
        for trial in 0..200 {
            let (w, h) = (5 + trial % 23, 3 + trial % 11);
            let density = [30u64, 45, 55, 70][trial % 4];
            let mut mask = vec![false; w * h];
            for m in &mut mask {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                *m = (seed >> 33) % 100 < density;
            }
            let rows: Vec<String> = (0..h)
                .map(|y| {
                    (0..w)
                        .map(|x| if mask[y * w + x] { '#' } else { '.' })
                        .collect()
                })
                .collect();
            let rows: Vec<&str> = rows.iter().map(String::as_str).collect();
            let (runs, starts) = runs_of(&rows);
            let mut s = ComponentScratch::default();
            s.label(&runs, &starts, 1, 0);
            let mut seen = vec![false; w * h];
            let mut want = Vec::new();
            for start in 0..w * h {
                if !mask[start] || seen[start] {
                    continue;
                }
                let (mut pixels, mut bbox) = (0u32, [u16::MAX, u16::MAX, 0u16, 0u16]);
                let mut stack = vec![start];
                seen[start] = true;
                while let Some(p) = stack.pop() {
                    let (x, y) = ((p % w) as i64, (p / w) as i64);
                    pixels += 1;
                    bbox = [
                        bbox[0].min(x as u16),
                        bbox[1].min(y as u16),
                        bbox[2].max(x as u16),
                        bbox[3].max(y as u16),
                    ];
                    for (dx, dy) in (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (dx, dy))) {
                        let (nx, ny) = (x + dx, y + dy);
                        if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                            continue;
                        }
                        let q = ny as usize * w + nx as usize;
                        if mask[q] && !seen[q] {
                            seen[q] = true;
                            stack.push(q);
                        }
                    }
                }
                want.push((pixels, bbox));
            }
            let got: Vec<(u32, [u16; 4])> =
                s.components.iter().map(|c| (c.pixels, c.bbox)).collect();
            assert_eq!(got, want, "trial {trial}");
        }
    }

    #[test]
    fn u_shape_merges_late() {
        let (runs, starts) = runs_of(&["#...#", "#...#", "#####"]);
        let mut s = ComponentScratch::default();
        s.label(&runs, &starts, 1, 0);
        assert_eq!(s.components.len(), 1);
        assert_eq!(s.components[0].pixels, 9);
    }
}
