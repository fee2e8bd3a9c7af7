//! A dense row-major 2-D array: ground-truth disparity and depth maps, masks.

/// A `width` × `height` row-major grid of `T` (pixel `(u, v)` at `data[v * width + u]`).
#[derive(Debug, Clone, PartialEq)]
pub struct Raster<T> {
    width: u32,
    height: u32,
    data: Vec<T>,
}

impl<T: Copy + Default> Raster<T> {
    /// A grid filled with `T::default()` (0 for numbers: "invalid" in KITTI's encodings).
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, data: vec![T::default(); width as usize * height as usize] }
    }

    /// Wraps row-major data; `None` unless `data.len() == width * height`.
    pub fn from_vec(width: u32, height: u32, data: Vec<T>) -> Option<Self> {
        (data.len() == width as usize * height as usize).then_some(Self { width, height, data })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The value at `(u, v)`; panics outside the grid.
    #[inline]
    pub fn get(&self, u: u32, v: u32) -> T {
        assert!(u < self.width && v < self.height, "({u}, {v}) outside {}x{}", self.width, self.height);
        self.data[v as usize * self.width as usize + u as usize]
    }

    /// Sets the value at `(u, v)`; panics outside the grid.
    #[inline]
    pub fn set(&mut self, u: u32, v: u32, value: T) {
        assert!(u < self.width && v < self.height, "({u}, {v}) outside {}x{}", self.width, self.height);
        self.data[v as usize * self.width as usize + u as usize] = value;
    }

    /// Row-major values.
    pub fn as_slice(&self) -> &[T] {
        &self.data
    }

    /// Row-major values, mutable.
    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.data
    }

    /// The row-major values.
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }

    /// Row `v`.
    pub fn row(&self, v: u32) -> &[T] {
        let w = self.width as usize;
        &self.data[v as usize * w..(v as usize + 1) * w]
    }

    /// A grid of the same size with `f` applied to every value.
    pub fn map<U: Copy + Default>(&self, f: impl Fn(T) -> U) -> Raster<U> {
        Raster { width: self.width, height: self.height, data: self.data.iter().map(|&x| f(x)).collect() }
    }
}

impl Raster<f32> {
    /// Bilinear interpolation at sub-pixel `(x, y)` (pixel centres at integers), or `None`
    /// when outside the grid or when one of the four neighbours is invalid (≤ 0). Disparity
    /// is an affine function of the pixel position on any plane, so this is exact inside a
    /// planar region.
    pub fn bilinear(&self, x: f32, y: f32) -> Option<f32> {
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        let (x0, y0) = (x.floor() as u32, y.floor() as u32);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        if x0 >= self.width || y0 >= self.height {
            return None;
        }
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let q = [self.get(x0, y0), self.get(x1, y0), self.get(x0, y1), self.get(x1, y1)];
        if q.iter().any(|&d| d <= 0.0) {
            return None;
        }
        let top = q[0] + (q[1] - q[0]) * fx;
        let bottom = q[2] + (q[3] - q[2]) * fx;
        Some(top + (bottom - top) * fy)
    }

    /// Number of valid (> 0) values.
    pub fn count_valid(&self) -> usize {
        self.data.iter().filter(|&&d| d > 0.0).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_is_exact_on_affine_data_and_refuses_holes() {
        let mut r = Raster::<f32>::new(4, 3);
        for v in 0..3 {
            for u in 0..4 {
                r.set(u, v, 1.0 + 2.0 * u as f32 + 0.5 * v as f32);
            }
        }
        assert!((r.bilinear(1.25, 0.5).unwrap() - (1.0 + 2.5 + 0.25)).abs() < 1e-6);
        r.set(2, 1, 0.0);
        assert_eq!(r.bilinear(1.5, 0.5), None);
        assert_eq!(r.bilinear(-0.1, 0.0), None);
        assert!(Raster::from_vec(2, 2, vec![0u8; 3]).is_none());
    }
}
