//! A LiDAR scan's points as every reader returns them.

/// A scan's points in the LiDAR frame, struct-of-arrays, in file order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LidarPoints {
    /// Positions in metres, LiDAR frame.
    pub xyz: Vec<[f64; 3]>,
    /// Intensity, when the file has one.
    pub intensity: Option<Vec<f32>>,
    /// Semantic label, when the file has one.
    pub label: Option<Vec<i32>>,
}

impl LidarPoints {
    /// Empty, with room for `n` points.
    pub fn with_capacity(n: usize, intensity: bool, label: bool) -> Self {
        Self {
            xyz: Vec::with_capacity(n),
            intensity: intensity.then(|| Vec::with_capacity(n)),
            label: label.then(|| Vec::with_capacity(n)),
        }
    }
    /// Number of points.
    pub fn len(&self) -> usize {
        self.xyz.len()
    }
    /// True without points.
    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }
}
