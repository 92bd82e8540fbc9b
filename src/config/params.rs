//! Stage parameters: what the pipeline spec sets for the stages.
use thermoflow_operators::clustering::{ClusterParams, MergeParams};
use thermoflow_operators::fusion::Fusion;
use thermoflow_operators::selection::SelectionParams;
use thermoflow_operators::visibility::VisibilityParams;

/// Which surfaces occlude in a camera's visibility test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OccluderScope {
    /// The scan's own points (streams scan by scan).
    #[default]
    Scan,
    /// Every registered scan of the room (a room's scans are held together).
    Room,
}

/// How colour and raw counts are read at a projected pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Sampling {
    /// The pixel (floor(u + 0.5), floor(v + 0.5)) (DESIGN §3).
    #[default]
    Nearest,
    /// Bilinear over the four neighbours that hold the point's own surface (never across an
    /// occlusion edge); temperatures from the unrounded raw value, `tir_raw` rounded.
    Bilinear,
}

/// Pipeline parameters the stages read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageParams {
    /// Project into the RGB camera (false: the RGB columns are null, rgb_visible false, and
    /// no RGB image is read).
    pub rgb: bool,
    /// Project into the TIR camera and convert to temperatures (false: TIR columns and
    /// temperatures are null, no TIR image is read).
    pub tir: bool,
    /// Find elements (the elements and element_points tables).
    pub elements: bool,
    /// Occlusion test of the RGB camera.
    pub rgb_visibility: VisibilityParams,
    /// Occlusion test of the TIR camera.
    pub tir_visibility: VisibilityParams,
    /// Occluders of the RGB camera.
    pub rgb_scope: OccluderScope,
    /// Occluders of the TIR camera.
    pub tir_scope: OccluderScope,
    /// Pixel sampling of the RGB image.
    pub rgb_sampling: Sampling,
    /// Pixel sampling of the TIR image.
    pub tir_sampling: Sampling,
    /// Multi-view fusion of the RGB samples.
    pub rgb_fusion: Fusion,
    /// Multi-view fusion of the TIR samples.
    pub tir_fusion: Fusion,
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
}

impl Default for StageParams {
    /// The trimodal-360 pipeline: both cameras, elements, the operators' default parameters.
    fn default() -> Self {
        Self {
            rgb: true,
            tir: true,
            elements: true,
            rgb_visibility: VisibilityParams::default(),
            tir_visibility: VisibilityParams::default(),
            rgb_scope: OccluderScope::default(),
            tir_scope: OccluderScope::default(),
            rgb_sampling: Sampling::default(),
            tir_sampling: Sampling::default(),
            rgb_fusion: Fusion::Off,
            tir_fusion: Fusion::Off,
            selection: SelectionParams::default(),
            clustering: ClusterParams::default(),
            merge: MergeParams::default(),
            register_head: false,
            register_icp: false,
        }
    }
}

impl StageParams {
    /// True when some camera needs the room's other scans.
    pub fn needs_room(&self) -> bool {
        (self.rgb && (self.rgb_scope == OccluderScope::Room || self.rgb_fusion != Fusion::Off))
            || (self.tir && (self.tir_scope == OccluderScope::Room || self.tir_fusion != Fusion::Off))
    }

    /// True when the scans' poses are estimated from the room's scans (stages "Head", "ICP").
    pub fn registers_from_room(&self) -> bool {
        self.register_head || self.register_icp
    }

    /// True when a scan's result depends on the room's other scans: a change to any of them
    /// recomputes the room, and nothing is processed before the room is complete.
    pub fn ties_room(&self) -> bool {
        self.needs_room() || self.registers_from_room()
    }
}
