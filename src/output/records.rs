//! The records the stages hand to the sinks: a scan's summary or why it was skipped, its
//! stage times, and its points with a temperature kept for the room-level stages.
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Seconds spent in each stage of one scan.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    /// Reading and decoding pose, LiDAR and images.
    pub load: f64,
    /// Rig kinematics and station mapping.
    pub register: f64,
    /// Point spacing and the scan's surface mesh (occluders).
    pub surface: f64,
    /// RGB projection, occlusion and sampling.
    pub project_rgb: f64,
    /// TIR projection, occlusion and sampling.
    pub project_tir: f64,
    /// Multi-view fusion (zero when off).
    #[serde(default)]
    pub fuse: f64,
    /// Raw counts to temperature.
    pub planck: f64,
    /// Collecting the points with a temperature for the element recognition.
    pub select: f64,
    /// Building and writing the points partition.
    pub write: f64,
    /// Run level: building and writing the elements tables of every room (the clustering
    /// itself runs inside the dataflow, overlapped with the scans).
    pub elements: f64,
}

/// One scan's part of a room's registration by encoder errors (run.json `registration`, and
/// the `registration` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanRegistration {
    /// Scan.
    pub scan: String,
    /// Correction added to the recorded yaw, degrees.
    pub yaw_correction_deg: f64,
    /// Correction added to the recorded pitch, degrees.
    pub pitch_correction_deg: f64,
    /// RMS point-to-plane distance of the scan's pairs at the registered poses, metres.
    pub rms_m: f64,
    /// Point pairs of the last round that involve the scan.
    pub pairs: usize,
    /// Gauss-Newton steps of the room's joint solve.
    pub iterations: usize,
    /// The room's solve converged (its last step moved no parameter by more than 1e-5).
    pub converged: bool,
    /// The scan keeps the head's pose (its correction beyond the limit, or too few pairs).
    pub held: bool,
    /// The station's reference scan (yaw 0, pitch 0): its angles define the frame.
    pub reference: bool,
}

/// A scan that could not be processed, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Skipped {
    /// Room name.
    pub room: String,
    /// Scan name.
    pub scan: String,
    /// One-line error naming the file.
    pub error: String,
    /// The file the scan's partition could not be written to and why (an output fault, not
    /// bad input). Not in run.json: a run with such a scan ends with that error instead,
    /// before it writes or removes anything else.
    #[serde(skip)]
    pub failed_write: Option<(std::path::PathBuf, String)>,
}

impl Skipped {
    /// Scan `room/scan` skipped for `e`; an [`crate::Error::Output`] is kept as a failed write.
    pub fn new(room: &str, scan: &str, e: &crate::Error) -> Self {
        let failed_write = match e {
            crate::Error::Output { path, cause } => Some((path.clone(), cause.clone())),
            _ => None,
        };
        Skipped { room: room.to_string(), scan: scan.to_string(), error: e.to_string(), failed_write }
    }
}

/// The result of one processed scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanSummary {
    /// Room name.
    pub room: String,
    /// Scan name.
    pub scan: String,
    /// Yaw in degrees as read.
    pub yaw_deg: f64,
    /// Pitch in degrees as read.
    pub pitch_deg: f64,
    /// Points in the scan.
    pub n_points: u64,
    /// RGB-visible points.
    pub n_rgb_visible: u64,
    /// TIR-visible points.
    pub n_tir_visible: u64,
    /// Inside the RGB image but occluded.
    pub n_rgb_occluded: u64,
    /// Inside the TIR image but occluded.
    pub n_tir_occluded: u64,
    /// TIR-visible points whose raw count has no finite temperature.
    pub n_temperature_undefined: u64,
    /// TIR-visible points without a temperature because their four nearest TIR pixels span
    /// more than the pipeline's `edge_k` (stage "Planck").
    #[serde(default)]
    pub n_temperature_edge: u64,
    /// TIR-visible points without a temperature because it matches the nearer surface beside
    /// them rather than their own (stage "Planck", the pipeline's `occluder_k`).
    #[serde(default)]
    pub n_temperature_occluder: u64,
    /// Lowest temperature, °C (None without any).
    pub t_min_c: Option<f32>,
    /// Highest temperature, °C.
    pub t_max_c: Option<f32>,
    /// LiDAR → room frame, row-major 4×4.
    pub lidar_to_world: Vec<f64>,
    /// The scan's angular point spacing, radians (for the element recognition).
    pub spacing_rad: f64,
    /// What the room's registration by encoder errors found for the scan, when it ran (the
    /// `registration` table).
    #[serde(default)]
    pub registration: Option<Box<ScanRegistration>>,
    /// Seconds per stage.
    pub times: StageTimes,
    /// Points with a temperature, for the element recognition (not in run.json).
    #[serde(skip)]
    pub thermal: Option<Arc<ScanThermal>>,
}

/// A scan's outcome, the record that reaches the run's final sinks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ScanOutcome {
    /// Processed and written.
    Done(ScanSummary),
    /// Skipped with an error.
    Skipped(Skipped),
}

/// A point with a temperature.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThermalPoint {
    /// Row in the scan's points table.
    pub point: u32,
    /// Room frame, metres.
    pub position: [f64; 3],
    /// °C.
    pub temperature_c: f32,
}

/// A point the TIR camera sampled without giving it a temperature: its row in the scan's
/// points table and its room-frame position (metres).
pub type Unmeasured = (u32, [f64; 3]);

/// Some of a scan's points with what the element recognition needs of the scan.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ScanPoints<C> {
    /// Room index in the campaign (name order).
    pub room: u32,
    /// Scan index within its room (name order).
    pub scan: u32,
    /// Scan name.
    pub name: String,
    /// The scan's LiDAR origin, room frame.
    pub origin: [f64; 3],
    /// The scan's angular point spacing, radians.
    pub spacing_rad: f64,
    /// Points.
    pub points: C,
}

impl<C> ScanPoints<C> {
    /// The same scan with other points.
    pub fn with_points<D>(&self, points: D) -> ScanPoints<D> {
        ScanPoints { room: self.room, scan: self.scan, name: self.name.clone(), origin: self.origin, spacing_rad: self.spacing_rad, points }
    }
}

/// The points of a scan that have a temperature, held until their room is complete (the
/// room-level selection needs them all), and those its TIR camera sees without one (for the
/// elements they lie on): 16 bytes per point where a list of [`ThermalPoint`] takes 32. Rows
/// are a bit set over the scan's points; positions are the LiDAR's own f32 coordinates with
/// the scan's room-from-LiDAR transform when those reproduce the room-frame positions bit for
/// bit (checked when built), else the room-frame positions themselves.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ThermalPoints {
    /// Bit `i % 64` of word `i / 64`: row `i` has a temperature.
    rows: Vec<u64>,
    /// °C, per row with a temperature.
    temperature_c: Vec<f32>,
    /// Per row with a temperature.
    positions: Positions,
    /// The rows with a TIR sample but no temperature, room frame (a thermal or occluder edge:
    /// a few per thousand).
    #[serde(default)]
    unmeasured: Vec<Unmeasured>,
}

/// Positions of [`ThermalPoints`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
enum Positions {
    /// Room frame.
    Room(Vec<[f64; 3]>),
    /// LiDAR frame and the room-from-LiDAR rotation (row-major) and translation.
    Lidar { rotation: [[f64; 3]; 3], translation: [f64; 3], xyz: Vec<[f32; 3]> },
}

impl Default for Positions {
    fn default() -> Self {
        Positions::Room(Vec::new())
    }
}

impl ThermalPoints {
    /// The rows of `temperature_c` that have one, at their room-frame positions `room`, which
    /// `room_from_lidar` made of `lidar` (docs/campaign-format.md; `room[i] = R·lidar[i] + t`, as
    /// [`thermoflow_operators::frames::apply_parts`] computes it); and the rows `sampled` by the
    /// TIR camera (a raw count) that have none.
    pub fn from_scan(
        temperature_c: &[Option<f32>],
        sampled: impl IntoIterator<Item = bool>,
        lidar: &[[f64; 3]],
        room: &[[f64; 3]],
        room_from_lidar: ([[f64; 3]; 3], [f64; 3]),
    ) -> Self {
        let (rotation, translation) = room_from_lidar;
        let mut rows = vec![0u64; temperature_c.len().div_ceil(64)];
        let mut temps = Vec::new();
        let mut xyz = Vec::new();
        let mut exact = true;
        for (i, t) in temperature_c.iter().enumerate() {
            let Some(t) = t else { continue };
            rows[i / 64] |= 1 << (i % 64);
            temps.push(*t);
            let narrow = lidar[i].map(|c| c as f32);
            exact = exact
                && thermoflow_operators::frames::apply_parts(&rotation, &translation, narrow.map(f64::from)).map(f64::to_bits)
                    == room[i].map(f64::to_bits);
            xyz.push(narrow);
        }
        let positions = if exact {
            Positions::Lidar { rotation, translation, xyz }
        } else {
            Positions::Room(temperature_c.iter().zip(room).filter(|(t, _)| t.is_some()).map(|(_, p)| *p).collect())
        };
        let unmeasured = temperature_c
            .iter()
            .zip(sampled)
            .enumerate()
            .filter(|(_, (t, s))| t.is_none() && *s)
            .map(|(i, _)| (i as u32, room[i]))
            .collect();
        ThermalPoints { rows, temperature_c: temps, positions, unmeasured }
    }

    /// Points given in the room frame, with the rows sampled without a temperature
    /// (`unmeasured`, room frame); None unless `point` is strictly increasing (the rows are a
    /// bit set, so in row order).
    pub fn from_points(points: &[ThermalPoint], unmeasured: Vec<Unmeasured>) -> Option<Self> {
        if points.windows(2).any(|w| w[1].point <= w[0].point) {
            return None;
        }
        let n = points.last().map_or(0, |p| p.point as usize + 1);
        let mut rows = vec![0u64; n.div_ceil(64)];
        for p in points {
            rows[p.point as usize / 64] |= 1 << (p.point % 64);
        }
        let temperature_c = points.iter().map(|p| p.temperature_c).collect();
        Some(ThermalPoints { rows, temperature_c, positions: Positions::Room(points.iter().map(|p| p.position).collect()), unmeasured })
    }

    /// The rows sampled by the TIR camera without a temperature, room frame, in row order.
    pub fn unmeasured(&self) -> &[Unmeasured] {
        &self.unmeasured
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.temperature_c.len()
    }

    /// True without points.
    pub fn is_empty(&self) -> bool {
        self.temperature_c.is_empty()
    }

    /// The points in row order.
    pub fn iter(&self) -> impl Iterator<Item = ThermalPoint> + Clone + '_ {
        let rows = self.rows.iter().enumerate().flat_map(|(w, &word)| {
            let mut bits = word;
            std::iter::from_fn(move || {
                (bits != 0).then(|| {
                    let b = bits.trailing_zeros();
                    bits &= bits - 1;
                    (w * 64) as u32 + b
                })
            })
        });
        rows.zip(&self.temperature_c).enumerate().map(|(k, (point, &temperature_c))| ThermalPoint {
            point,
            position: match &self.positions {
                Positions::Room(p) => p[k],
                Positions::Lidar { rotation, translation, xyz } => {
                    thermoflow_operators::frames::apply_parts(rotation, translation, xyz[k].map(f64::from))
                }
            },
            temperature_c,
        })
    }
}

/// The points of a scan that have a temperature: the input of the room's selection.
pub type ScanThermal = ScanPoints<ThermalPoints>;

#[cfg(test)]
mod tests {
    use super::*;
    use thermoflow_operators::frames::apply_parts;

    /// A scan's points: f32 LiDAR coordinates, a turned and shifted room frame, a temperature
    /// on two rows in three.
    type Scan = (Vec<Option<f32>>, Vec<[f64; 3]>, Vec<[f64; 3]>, ([[f64; 3]; 3], [f64; 3]));

    fn scan(n: usize, narrow: bool) -> Scan {
        let (s, c) = 0.3f64.sin_cos();
        let parts = ([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], [1.25, -0.7, 1.4]);
        let lidar: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let p = [(i as f64 * 0.37).sin() * 4.0, (i as f64 * 0.11).cos() * 3.0, i as f64 * 1e-3 + 0.1];
                if narrow {
                    p.map(|x| f64::from(x as f32))
                } else {
                    p
                }
            })
            .collect();
        let room = lidar.iter().map(|p| apply_parts(&parts.0, &parts.1, *p)).collect();
        let temps = (0..n).map(|i| (i % 3 != 1).then_some(20.0 + i as f32 * 0.01)).collect();
        (temps, lidar, room, parts)
    }

    fn plain(temps: &[Option<f32>], room: &[[f64; 3]]) -> Vec<ThermalPoint> {
        temps
            .iter()
            .zip(room)
            .enumerate()
            .filter_map(|(i, (t, p))| Some(ThermalPoint { point: i as u32, position: *p, temperature_c: (*t)? }))
            .collect()
    }

    #[test]
    fn thermal_points_give_back_the_room_positions_bit_for_bit() {
        for narrow in [true, false] {
            let (temps, lidar, room, parts) = scan(1000, narrow);
            // Four rows in five sampled: those of them without a temperature are unmeasured.
            let sampled: Vec<bool> = (0..temps.len()).map(|i| i % 5 != 0).collect();
            let held = ThermalPoints::from_scan(&temps, sampled.iter().copied(), &lidar, &room, parts);
            let unmeasured: Vec<Unmeasured> =
                (0..temps.len()).filter(|&i| temps[i].is_none() && sampled[i]).map(|i| (i as u32, room[i])).collect();
            assert!(!unmeasured.is_empty());
            assert_eq!(held.unmeasured(), unmeasured.as_slice());
            // f32 LiDAR coordinates are held as such; others as room-frame positions.
            assert_eq!(matches!(held.positions, Positions::Lidar { .. }), narrow);
            let expected = plain(&temps, &room);
            let got: Vec<ThermalPoint> = held.iter().collect();
            assert_eq!(got.len(), held.len());
            for (a, b) in got.iter().zip(&expected) {
                assert_eq!((a.point, a.temperature_c.to_bits()), (b.point, b.temperature_c.to_bits()));
                assert_eq!(a.position.map(f64::to_bits), b.position.map(f64::to_bits));
            }
            assert_eq!(got.len(), expected.len());
            let again = ThermalPoints::from_points(&expected, unmeasured.clone()).expect("increasing");
            assert_eq!(again.iter().collect::<Vec<_>>(), expected);
            assert_eq!(again.unmeasured(), unmeasured.as_slice());
            assert!(ThermalPoints::from_points(&[expected[1].clone(), expected[0].clone()], Vec::new()).is_none());
        }
    }

    #[test]
    fn a_room_position_the_transform_does_not_reproduce_keeps_the_room_frame() {
        let (temps, lidar, mut room, parts) = scan(200, true);
        room[5][2] += 1e-12;
        let held = ThermalPoints::from_scan(&temps, std::iter::repeat(true), &lidar, &room, parts);
        assert!(matches!(held.positions, Positions::Room(_)));
        assert_eq!(held.iter().collect::<Vec<_>>(), plain(&temps, &room));
    }
}
