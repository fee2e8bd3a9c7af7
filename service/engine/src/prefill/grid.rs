//! The network's initial disparity computed at the feature grid's scale instead of from the
//! full-resolution pre-fill: the pre-fill was the largest fixed cost before the encoder,
//! 8-19 ms, yet the loop starts from one value per 16x16 block.
//!
//! The sparse points go into a map at `1/cell` of the padded frame (a z-buffer: the nearest
//! depth of a cell wins, as IP-Basic's inverted-depth dilation lets it win), every empty cell
//! takes its nearest valid cell's depth (the exact Euclidean fill of [`super::nearest`]), and
//! each feature block averages the disparities of its cells: the contract's
//! `known_block_mean` of a nearest-neighbour pre-fill, with cells in place of pixels. At
//! KITTI size that is 624x192 cells instead of 1242x375 pixels, about 1/4 of the pixels of
//! the nearest fill alone and none of IP-Basic's filters.
//! `cargo run --release -p graft-engine --example prefill_timing` times it beside the
//! full-resolution pre-fills; `graftd eval --network-init` scores both starts.

use super::nearest::NearestFill;
use super::VALID_DEPTH;

/// The cell side (pixels): 2 when it divides the block. Cells of 4 px cost a third as much
/// (0.18 vs 0.6 ms) but started the network measurably worse on the two real KITTI frames
/// (t = 8 Bad1 59.0 vs 58.2 %); 2 px matches the full-resolution start there and beats it on
/// the held-out sim set (`graftd eval --network-init`, model card).
fn cell_for(block: usize) -> usize {
    [2, 1].into_iter().find(|&c| block.is_multiple_of(c)).unwrap_or(1)
}

/// What one grid pre-fill did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GridPrefillStats {
    /// Points that landed in the map.
    pub points: usize,
    /// Cells that held a point (after the z-buffer).
    pub cells_with_points: usize,
    /// Cells in the map.
    pub cells: usize,
}

/// Scratch for one padded frame size and feature block; allocates nothing after `new`.
#[derive(Debug)]
pub struct GridPrefill {
    /// Padded frame size (pixels) and feature block (pixels).
    padded_width: usize,
    padded_height: usize,
    block: usize,
    /// Cell side (pixels) and the map's size in cells.
    cell: usize,
    cells_x: usize,
    cells_y: usize,
    /// Depth per cell (0 = empty), then its disparity.
    depth: Vec<f32>,
    nearest: NearestFill,
    points: usize,
}

impl GridPrefill {
    /// For a `padded_width x padded_height` frame (multiples of `block`) and feature blocks
    /// of `block x block` pixels.
    pub fn new(padded_width: usize, padded_height: usize, block: usize) -> Self {
        assert!(block > 0 && padded_width.is_multiple_of(block) && padded_height.is_multiple_of(block));
        let cell = cell_for(block);
        let (cells_x, cells_y) = (padded_width / cell, padded_height / cell);
        let mut grid = Self {
            padded_width,
            padded_height,
            block,
            cell,
            cells_x,
            cells_y,
            depth: vec![0.0; cells_x * cells_y],
            nearest: NearestFill::default(),
            points: 0,
        };
        // A point in every cell row sizes every scratch buffer of the nearest fill.
        for y in 0..cells_y {
            grid.depth[y * cells_x + (y * 37) % cells_x] = 10.0;
        }
        grid.nearest.fill(&mut grid.depth, cells_x);
        grid.clear();
        grid
    }

    /// Size of the feature grid [`Self::finish`] writes: `(width, height)` in blocks.
    pub fn feature_size(&self) -> (usize, usize) {
        (self.padded_width / self.block, self.padded_height / self.block)
    }

    /// Forgets the points added so far.
    pub fn clear(&mut self) {
        self.depth.fill(0.0);
        self.points = 0;
    }

    /// Adds a point at padded pixel `(x, y)` with `depth` metres; invalid depths and points
    /// outside the padded frame are ignored.
    #[inline]
    pub fn add(&mut self, x: usize, y: usize, depth: f32) {
        if depth.is_nan() || depth <= VALID_DEPTH || x >= self.padded_width || y >= self.padded_height {
            return;
        }
        let cell = &mut self.depth[(y / self.cell) * self.cells_x + x / self.cell];
        if *cell == 0.0 || depth < *cell {
            *cell = depth;
        }
        self.points += 1;
    }

    /// Adds every valid pixel of a `width`-wide sparse depth map whose pixel `(0, 0)` sits at
    /// padded `(left, top)`.
    pub fn add_map(&mut self, sparse: &[f32], width: usize, left: usize, top: usize) {
        for (y, row) in sparse.chunks_exact(width).enumerate() {
            // Most rows of a LiDAR map are empty: test a whole row first.
            if row.iter().all(|&v| v.is_nan() || v <= VALID_DEPTH) {
                continue;
            }
            for (x, &z) in row.iter().enumerate() {
                self.add(x + left, y + top, z);
            }
        }
    }

    /// Completes the map and writes the initial disparity at the feature grid into `out`
    /// (`feature_size`, in feature pixels: frame disparity / block). With no point at all,
    /// `out` is all zero (RAFT-Stereo's zero initialisation).
    pub fn finish(&mut self, focal_baseline: f32, out: &mut [f32]) -> GridPrefillStats {
        let (fw, fh) = self.feature_size();
        assert_eq!(out.len(), fw * fh);
        let (valid, _) = self.nearest.fill(&mut self.depth, self.cells_x);
        let stats =
            GridPrefillStats { points: self.points, cells_with_points: valid, cells: self.depth.len() };
        if valid == 0 {
            out.fill(0.0);
            return stats;
        }
        // Disparity in feature pixels per cell, then the block means (every cell is filled).
        let scale = focal_baseline / self.block as f32;
        for d in &mut self.depth {
            *d = scale / *d;
        }
        let per_block = self.block / self.cell;
        let norm = 1.0 / (per_block * per_block) as f32;
        out.fill(0.0);
        for cy in 0..self.cells_y {
            let row = &self.depth[cy * self.cells_x..(cy + 1) * self.cells_x];
            let out_row = &mut out[(cy / per_block) * fw..][..fw];
            for (o, cells) in out_row.iter_mut().zip(row.chunks_exact(per_block)) {
                *o += cells.iter().sum::<f32>();
            }
        }
        for o in out.iter_mut() {
            *o *= norm;
        }
        stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_point_sets_every_block_to_its_disparity() {
        let mut grid = GridPrefill::new(64, 32, 16);
        grid.add(10, 20, 20.0);
        let mut out = vec![9.0; 4 * 2];
        let stats = grid.finish(400.0, &mut out);
        assert_eq!((stats.points, stats.cells_with_points, stats.cells), (1, 1, 32 * 16));
        // 400 / 20 = 20 px in the frame, 20 / 16 at the feature grid.
        assert!(out.iter().all(|&v| (v - 1.25).abs() < 1e-6), "{out:?}");
    }

    #[test]
    fn the_nearest_point_of_a_cell_wins_and_blocks_average_their_cells() {
        let mut grid = GridPrefill::new(32, 16, 16);
        // Two points in the same 2x2 cell: the nearer (10 m) wins over 40 m.
        grid.add(1, 1, 40.0);
        grid.add(0, 0, 10.0);
        // A far point in the right block's last cell column.
        grid.add(31, 1, 40.0);
        let mut out = vec![0.0; 2];
        let stats = grid.finish(160.0, &mut out);
        assert_eq!((stats.points, stats.cells_with_points), (3, 2));
        // Left block: every cell nearest to the 10 m cell (16 px / 16 = 1.0).
        assert!((out[0] - 1.0).abs() < 1e-6, "{out:?}");
        // Right block (cell columns 8..16): each is nearer the 40 m cell (column 15) than
        // the 10 m one (column 0), so all of it takes 40 m: 4 px / 16 = 0.25.
        assert!((out[1] - 0.25).abs() < 1e-6, "{out:?}");
    }

    #[test]
    fn no_point_gives_zero_and_clear_forgets() {
        let mut grid = GridPrefill::new(32, 32, 16);
        let mut out = vec![5.0; 4];
        grid.add(3, 3, 0.05); // below the valid depth
        grid.add(40, 3, 10.0); // outside
        assert_eq!(grid.finish(100.0, &mut out).cells_with_points, 0);
        assert_eq!(out, vec![0.0; 4]);
        grid.add(3, 3, 10.0);
        grid.clear();
        assert_eq!(grid.finish(100.0, &mut out).points, 0);
        assert_eq!(out, vec![0.0; 4]);
    }

    #[test]
    fn a_map_adds_its_valid_pixels_at_the_padding_offset() {
        let mut grid = GridPrefill::new(32, 32, 16);
        let mut sparse = vec![0.0; 20 * 10];
        sparse[5 * 20 + 7] = 8.0;
        grid.add_map(&sparse, 20, 6, 11);
        let mut out = vec![0.0; 4];
        assert_eq!(grid.finish(80.0, &mut out).points, 1);
        assert!(out.iter().all(|&v| (v - 10.0 / 16.0).abs() < 1e-6), "{out:?}");
    }
}
