//! Stage parameters: what the pipeline spec sets for the stages.
use thermoflow_operators::clustering::{ClusterParams, MergeParams};
use thermoflow_operators::fusion::Fusion;
use thermoflow_operators::selection::SelectionParams;
use thermoflow_operators::visibility::VisibilityParams;

/// A word that a spec or a command line names one value of an enum by, parsed once into
/// the enum. `NAMES[i]` is the word of `VALUES[i]`.
pub trait Word: Sized + Copy + PartialEq + 'static {
    /// The words, in the order of [`Word::VALUES`].
    const NAMES: &'static [&'static str];
    /// The values.
    const VALUES: &'static [Self];

    /// The value a word names, None for an unknown word.
    fn from_word(s: &str) -> Option<Self> {
        Self::NAMES.iter().position(|n| *n == s).map(|i| Self::VALUES[i])
    }

    /// The word of a value.
    fn word(self) -> &'static str {
        let i = Self::VALUES.iter().position(|v| *v == self).expect("every value has a word");
        Self::NAMES[i]
    }
}

/// One of the rig's two cameras, as calibration.toml (`[cameras.rgb]`, `[cameras.tir]`), the
/// pipeline specs (`camera = "rgb"`) and the commands (`--camera rgb`) name them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CameraName {
    /// The RGB camera.
    Rgb,
    /// The thermal (TIR) camera.
    Tir,
}

impl Word for CameraName {
    const NAMES: &'static [&'static str] = &["rgb", "tir"];
    const VALUES: &'static [Self] = &[CameraName::Rgb, CameraName::Tir];
}

impl std::fmt::Display for CameraName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.word())
    }
}

impl serde::Serialize for CameraName {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.word())
    }
}

impl std::str::FromStr for CameraName {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::from_word(s).ok_or_else(|| format!("unknown camera \"{s}\" (rgb or tir)"))
    }
}

/// Which surfaces occlude in a camera's visibility test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum OccluderScope {
    /// The scan's own points (streams scan by scan).
    #[default]
    Scan,
    /// The scan's own points, and the room's other registered scans where the scan's LiDAR
    /// took no sample (beyond its field of view, or no return): occluders its camera can see
    /// that its LiDAR could not (a room's scans are held together).
    Unseen,
    /// Every registered scan of the room (a room's scans are held together).
    Room,
}

impl Word for OccluderScope {
    const NAMES: &'static [&'static str] = &["scan", "unseen", "room"];
    const VALUES: &'static [Self] = &[OccluderScope::Scan, OccluderScope::Unseen, OccluderScope::Room];
}

/// How colour and raw counts are read at a projected pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum Sampling {
    /// The pixel (floor(u + 0.5), floor(v + 0.5)) (docs/campaign-format.md).
    #[default]
    Nearest,
    /// Bilinear over the four neighbours that hold the point's own surface (never across an
    /// occlusion edge); temperatures from the unrounded raw value, `tir_raw` rounded.
    Bilinear,
}

impl Word for Sampling {
    const NAMES: &'static [&'static str] = &["nearest", "bilinear"];
    const VALUES: &'static [Self] = &[Sampling::Nearest, Sampling::Bilinear];
}

/// What the pipeline asks of one camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraParams {
    /// Project into the camera (false: its columns are null, nothing is visible to it, and
    /// its images are not read; for the TIR camera, no temperatures either).
    pub on: bool,
    /// Occlusion test.
    pub visibility: VisibilityParams,
    /// Occluders.
    pub scope: OccluderScope,
    /// Pixel sampling.
    pub sampling: Sampling,
    /// Multi-view fusion of the samples.
    pub fusion: Fusion,
    /// In an image-based room whose import recorded that every point's reference view
    /// observed it (room.toml `[sfm] observed`), the camera sees each of its view's points
    /// there without an occlusion test (scope "scan", no fusion).
    pub trust_observations: bool,
}

impl CameraParams {
    /// A camera projected into with the operators' defaults.
    pub fn enabled() -> Self {
        CameraParams {
            on: true,
            visibility: VisibilityParams::default(),
            scope: OccluderScope::default(),
            sampling: Sampling::default(),
            fusion: Fusion::Off,
            trust_observations: false,
        }
    }

    /// True when the camera needs the room's other scans (room-scope occluders or fusion).
    pub fn needs_room(&self) -> bool {
        self.on && (self.scope != OccluderScope::Scan || self.fusion != Fusion::Off)
    }
}

/// The default of [`StageParams::thermal_edge_k`]: about 30 times the NETD of a
/// radiometric microbolometer (35 mK), so noise never reaches it, and the step that puts a
/// point more than 1 K off when its pixel sees the other side.
pub const DEFAULT_THERMAL_EDGE_K: f64 = 1.0;

/// The default of [`StageParams::occluder_edge_k`]: the same step as the edge test's.
pub const DEFAULT_OCCLUDER_EDGE_K: f64 = 1.0;

/// Pipeline parameters the stages read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageParams {
    /// The RGB camera.
    pub rgb: CameraParams,
    /// The TIR camera (and the temperatures).
    pub tir: CameraParams,
    /// Stage "Planck": a point whose four nearest TIR pixels (those a bilinear sample blends)
    /// span more than this many kelvin, at the point's own emissivity and distance, gets no
    /// temperature (its thermal footprint straddles an edge, so its pixel may see another
    /// surface; counted in run.json as `thermal_edge`). None: every visible point keeps the
    /// temperature of its pixel.
    pub thermal_edge_k: Option<f64>,
    /// Stage "Planck": a point whose temperature matches the nearer surface beside it in the
    /// thermal image rather than its own surface's, the two more than this many kelvin apart,
    /// gets no temperature (a silhouette the depth test put a few pixels off lets it see the
    /// occluder; `thermoflow_operators::borrowed`; counted in run.json as `occluder_edge`).
    /// None: not tested. Not applied where the TIR camera fuses views.
    pub occluder_edge_k: Option<f64>,
    /// Find elements (the elements and element_points tables).
    pub elements: bool,
    /// Hot/cold selection of the element recognition.
    pub selection: SelectionParams,
    /// Clustering of the selected points.
    pub clustering: ClusterParams,
    /// Merging of a room's clusters that are fragments of one element.
    pub merge: MergeParams,
    /// Stage "Head": register each room's scans with the head's axes self-calibrated from
    /// that room's scans (calibration.toml untouched) instead of its design values.
    pub register_head: bool,
    /// Stage "ICP": each room's scan poses refined from the head's by multi-view
    /// point-to-plane ICP over the room's scans.
    pub register_icp: bool,
    /// Stage "Encoders": each room's scans registered by their encoder errors (a yaw and a
    /// pitch correction per scan) and, with `register_head`, the head's axes, estimated
    /// together from the room's scans.
    pub register_encoders: bool,
}

impl Default for StageParams {
    /// The trimodal-360 pipeline: both cameras, elements, the operators' default parameters.
    fn default() -> Self {
        Self {
            rgb: CameraParams::enabled(),
            tir: CameraParams::enabled(),
            thermal_edge_k: Some(DEFAULT_THERMAL_EDGE_K),
            occluder_edge_k: Some(DEFAULT_OCCLUDER_EDGE_K),
            elements: true,
            selection: SelectionParams::default(),
            clustering: ClusterParams::default(),
            merge: MergeParams::default(),
            register_head: false,
            register_icp: false,
            register_encoders: false,
        }
    }
}

impl StageParams {
    /// True when some camera needs the room's other scans.
    pub fn needs_room(&self) -> bool {
        self.rgb.needs_room() || self.tir.needs_room()
    }

    /// True when every camera that needs the room reads the other scans only as splat clouds
    /// (splat occluders, room scope, fusion): then a room member keeps its points only there.
    pub fn room_in_splats(&self) -> bool {
        let cams: Vec<&CameraParams> = [&self.rgb, &self.tir].into_iter().filter(|c| c.needs_room()).collect();
        !cams.is_empty()
            && cams.iter().all(|c| {
                c.visibility.occluders == thermoflow_operators::visibility::Occluders::Splat
                    && c.scope == OccluderScope::Room
                    && c.fusion != Fusion::Off
            })
    }

    /// The parameters of one camera.
    pub fn camera(&self, name: CameraName) -> &CameraParams {
        match name {
            CameraName::Rgb => &self.rgb,
            CameraName::Tir => &self.tir,
        }
    }

    /// True when the scans' poses are estimated from the room's scans (stages "Head", "ICP").
    pub fn registers_from_room(&self) -> bool {
        self.register_head || self.register_icp || self.register_encoders
    }

    /// True when a scan's result depends on the room's other scans: a change to any of them
    /// recomputes the room, and nothing is processed before the room is complete.
    pub fn ties_room(&self) -> bool {
        self.needs_room() || self.registers_from_room()
    }
}
