//! Disparity results: an `[f32]` payload with a [`DisparityHeader`] as user header. The
//! payload holds the disparity in pixels at the full input resolution (row-major, 0 =
//! invalid), then, when the header's [`DisparityHeader::confidence`] says so, a confidence
//! plane of the same size ([`ConfidenceKind`]): `width × height × planes` values.
//!
//! The fields mirror ROS 2 `stereo_msgs/DisparityImage` (`f`, `T`, `valid_window`,
//! `min_disparity`, `max_disparity`, `delta_d`) so a ROS 2 bridge maps them 1:1, and add what
//! an anytime result needs: iterations done, guidance, status and per-stage timings.

#[cfg(feature = "shm")]
use iceoryx2::prelude::ZeroCopySend;

/// Which LiDAR guidance produced the initial disparity the iterations started from. In
/// config files and on command lines it is its [`Guidance::name`] (serde, `FromStr`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    strum::IntoStaticStr,
    strum::EnumString,
    strum::VariantArray,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase", parse_err_ty = UnknownGuidance, parse_err_fn = UnknownGuidance::from)]
#[repr(u32)]
pub enum Guidance {
    /// Zero initial disparity: plain stereo.
    None = 0,
    /// Sparse LiDAR disparities at their pixels, zero elsewhere.
    Naive = 1,
    /// Sparse LiDAR densified by IP-Basic (plus nearest-neighbour fill of what remains).
    IpBasic = 2,
    /// Sparse LiDAR densified by the neural pre-fill network.
    Neural = 3,
}

impl Guidance {
    /// Decodes a raw header value.
    pub fn from_raw(raw: u32) -> Option<Self> {
        match raw {
            0 => Some(Self::None),
            1 => Some(Self::Naive),
            2 => Some(Self::IpBasic),
            3 => Some(Self::Neural),
            _ => None,
        }
    }

    /// Every guidance, in raw-value order.
    pub const ALL: &'static [Guidance] = <Self as strum::VariantArray>::VARIANTS;

    /// Lower-case name used in config files and logs (serde's too).
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// A name that is not a [`Guidance`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is not a guidance (none, naive, ipbasic, neural)")]
pub struct UnknownGuidance(pub String);

impl From<&str> for UnknownGuidance {
    fn from(name: &str) -> Self {
        Self(name.to_string())
    }
}

/// What the payload's second plane holds, if any ([`DisparityHeader::confidence`], as a
/// raw value).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ConfidenceKind {
    /// No second plane: the payload is the disparity alone.
    None = 0,
    /// Per pixel, the estimated probability in [0, 1] that its disparity is within 1 px of the
    /// truth; 0 where the disparity is invalid.
    WithinOnePx = 1,
}

impl ConfidenceKind {
    /// Decodes a raw header value.
    pub fn from_raw(raw: u32) -> Option<Self> {
        match raw {
            0 => Some(Self::None),
            1 => Some(Self::WithinOnePx),
            _ => None,
        }
    }

    /// Planes of the payload with this kind: 1, or 2 with a confidence.
    pub const fn planes(self) -> usize {
        match self {
            Self::None => 1,
            Self::WithinOnePx => 2,
        }
    }
}

/// Status bits of a result. Several may be set at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend), type_name("graft.ResultStatus.v3"))]
#[repr(C)]
pub struct ResultStatus {
    /// The set flags, an OR of the constants below; unknown bits are kept, not rejected.
    pub bits: u32,
}

impl ResultStatus {
    /// The loop stopped because another iteration would not have fit before the deadline.
    pub const DEADLINE_REACHED: u32 = 1 << 0;
    /// The loop stopped early because the updates fell below the convergence threshold.
    pub const CONVERGED_EARLY: u32 = 1 << 1;
    /// No iteration fitted: the published map is the LiDAR pre-fill itself.
    pub const PREFILL_ONLY: u32 = 1 << 2;
    /// No LiDAR scan arrived for this frame in time: the result is unguided.
    pub const MISSING_LIDAR: u32 = 1 << 3;
    /// Some input was repaired or partly rejected (e.g. non-finite points dropped).
    pub const DEGRADED_INPUT: u32 = 1 << 4;
    /// The result was published after its deadline.
    pub const DEADLINE_MISSED: u32 = 1 << 5;
    /// The loop stopped at the configured maximum number of iterations.
    pub const MAX_ITERATIONS: u32 = 1 << 6;
    /// No calibration was known: LiDAR could not be projected.
    pub const MISSING_CALIBRATION: u32 = 1 << 7;
    /// The engine produced non-finite values; they were published as 0 (no disparity).
    pub const NON_FINITE_OUTPUT: u32 = 1 << 8;
    /// graftd's registration check found that the LiDAR does not land where the images put
    /// it ([`DisparityHeader::registration`] says how): the guidance may mislead.
    pub const LIDAR_MISREGISTERED: u32 = 1 << 9;

    /// No flag set.
    pub const fn empty() -> Self {
        Self { bits: 0 }
    }

    /// True when every bit of `flag` is set.
    pub const fn contains(self, flag: u32) -> bool {
        self.bits & flag == flag
    }

    /// Sets the bits of `flag`.
    pub fn insert(&mut self, flag: u32) {
        self.bits |= flag;
    }

    /// Names of the set flags, for logs.
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        const NAMES: [(u32, &str); 10] = [
            (ResultStatus::DEADLINE_REACHED, "deadline_reached"),
            (ResultStatus::CONVERGED_EARLY, "converged_early"),
            (ResultStatus::PREFILL_ONLY, "prefill_only"),
            (ResultStatus::MISSING_LIDAR, "missing_lidar"),
            (ResultStatus::DEGRADED_INPUT, "degraded_input"),
            (ResultStatus::DEADLINE_MISSED, "deadline_missed"),
            (ResultStatus::MAX_ITERATIONS, "max_iterations"),
            (ResultStatus::MISSING_CALIBRATION, "missing_calibration"),
            (ResultStatus::NON_FINITE_OUTPUT, "non_finite_output"),
            (ResultStatus::LIDAR_MISREGISTERED, "lidar_misregistered"),
        ];
        NAMES.into_iter().filter(move |(bit, _)| self.bits & bit != 0).map(|(_, name)| name)
    }
}

/// Wall time of each stage of one frame, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend), type_name("graft.StageTimings.v3"))]
#[repr(C)]
pub struct StageTimings {
    /// Converting and padding the images.
    pub preprocess_us: u32,
    /// Projecting the LiDAR scan into the left camera.
    pub projection_us: u32,
    /// Densifying the sparse disparity (IP-Basic / neural).
    pub prefill_us: u32,
    /// Running the encoder (features, correlation pyramid, context).
    pub encoder_us: u32,
    /// All update iterations together (lookup + update graph).
    pub iterations_us: u32,
    /// Convex upsampling to full resolution, the full-resolution local match after it (when
    /// `engine.local_match` is on) and the confidence (when the result carries one).
    pub upsample_us: u32,
    /// Writing the result into shared memory and sending it.
    pub publish_us: u32,
    /// Frame set complete → result sent.
    pub total_us: u32,
}

/// A region of interest, as in ROS `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend), type_name("graft.ValidWindow.v3"))]
#[repr(C)]
pub struct ValidWindow {
    /// Leftmost column of the region, in pixels.
    pub x_offset: u32,
    /// Topmost row of the region, in pixels.
    pub y_offset: u32,
    /// Region width in pixels.
    pub width: u32,
    /// Region height in pixels.
    pub height: u32,
}

/// What graftd's registration check says of the calibration in use ([`Registration::verdict`]
/// as a raw value). The check compares how well the projected LiDAR agrees with the images'
/// own stereo match for the calibration as given and for the readings users get wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, strum::IntoStaticStr)]
#[strum(serialize_all = "snake_case")]
#[repr(u32)]
pub enum RegistrationVerdict {
    /// Not measured (yet): no guided frame scored, or the check is off.
    Unchecked = 0,
    /// The calibration agrees at least as well as every alternative tried.
    Agrees = 1,
    /// Too few textured LiDAR points in the image to say.
    Inconclusive = 2,
    /// The calibration agrees poorly and no alternative does clearly better.
    Poor = 3,
    /// The LiDAR agrees clearly better when its transform is read as reaching the camera's
    /// rectified frame (`--camera-frame rectified` in graft-bag and graft-ros2).
    RectifiedFrameBetter = 4,
    /// The LiDAR agrees clearly better moved by ([`Registration::shift_x_px`],
    /// [`Registration::shift_y_px`]) in the image: the extrinsic looks off by about that.
    ShiftBetter = 5,
}

impl RegistrationVerdict {
    /// Decodes a raw header value.
    pub fn from_raw(raw: u32) -> Option<Self> {
        match raw {
            0 => Some(Self::Unchecked),
            1 => Some(Self::Agrees),
            2 => Some(Self::Inconclusive),
            3 => Some(Self::Poor),
            4 => Some(Self::RectifiedFrameBetter),
            5 => Some(Self::ShiftBetter),
            _ => None,
        }
    }

    /// Snake-case name, for logs and status messages.
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// Whether the verdict means the LiDAR is misregistered
    /// ([`ResultStatus::LIDAR_MISREGISTERED`]).
    pub fn is_misregistered(self) -> bool {
        matches!(self, Self::Poor | Self::RectifiedFrameBetter | Self::ShiftBetter)
    }
}

/// graftd's registration check, as every result carries it (the same until the calibration
/// changes). Scores are the share of textured LiDAR points whose best stereo match lies within
/// 1 px of their LiDAR disparity: about 0.23 by chance, 0.7-0.8 on registered KITTI frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend), type_name("graft.Registration.v3"))]
#[repr(C)]
pub struct Registration {
    /// [`RegistrationVerdict`] as a raw value.
    pub verdict: u32,
    /// The calibration's score (0 while unchecked).
    pub score: f32,
    /// The best alternative's score (the rectified-frame reading or a shift; 0 while
    /// unchecked).
    pub alternative_score: f32,
    /// With [`RegistrationVerdict::ShiftBetter`], the shift in columns; 0 otherwise.
    pub shift_x_px: f32,
    /// With [`RegistrationVerdict::ShiftBetter`], the shift in rows; 0 otherwise.
    pub shift_y_px: f32,
    /// Textured points the score is over.
    pub points: u32,
}

impl Registration {
    /// The verdict as an enum, `None` when the raw value is unknown.
    pub fn verdict(&self) -> Option<RegistrationVerdict> {
        RegistrationVerdict::from_raw(self.verdict)
    }
}

/// User header of a disparity result sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend), type_name("graft.DisparityHeader.v3"))]
#[repr(C)]
pub struct DisparityHeader {
    /// Frame id of the input set.
    pub frame_id: u64,
    /// Capture stamp of the left image, monotonic ns.
    pub left_stamp_ns: u64,
    /// Capture stamp of the right image, monotonic ns.
    pub right_stamp_ns: u64,
    /// Stamp of the LiDAR scan used, monotonic ns; 0 = none.
    pub lidar_stamp_ns: u64,
    /// When the daemon had the complete input set, monotonic ns.
    pub complete_stamp_ns: u64,
    /// When the result was sent, monotonic ns.
    pub publish_stamp_ns: u64,
    /// The absolute deadline the loop worked to, monotonic ns.
    pub deadline_ns: u64,
    /// Map width in pixels (the left image's width).
    pub width: u32,
    /// Map height in pixels.
    pub height: u32,
    /// Focal length of the left camera in pixels (ROS `f`).
    pub focal_px: f32,
    /// Stereo baseline in metres (ROS `T`): depth Z = f·T/d.
    pub baseline_m: f32,
    /// Where the map is valid (ROS `valid_window`).
    pub valid_window: ValidWindow,
    /// Smallest disparity the network can report (ROS `min_disparity`).
    pub min_disparity: f32,
    /// Largest disparity searched (ROS `max_disparity`).
    pub max_disparity: f32,
    /// Smallest resolvable disparity step (ROS `delta_d`); 0 for a continuous estimate.
    pub delta_d: f32,
    /// Update iterations completed before publishing.
    pub iterations: u32,
    /// [`Guidance`] as a raw value.
    pub guidance: u32,
    /// LiDAR points that landed in the image and guided this frame.
    pub lidar_points_used: u32,
    /// Status bits.
    pub status: ResultStatus,
    /// [`ConfidenceKind`] as a raw value: whether a confidence plane follows the disparity.
    pub confidence: u32,
    /// Per-stage wall time.
    pub timings: StageTimings,
    /// graftd's LiDAR-camera registration check.
    pub registration: Registration,
}

impl DisparityHeader {
    /// Depth in metres for a disparity in pixels; `None` for an invalid (≤ 0) disparity.
    pub fn depth_m(&self, disparity_px: f32) -> Option<f32> {
        (disparity_px > 0.0).then(|| self.focal_px * self.baseline_m / disparity_px)
    }

    /// The guidance as an enum, `None` when the raw value is unknown.
    pub fn guidance(&self) -> Option<Guidance> {
        Guidance::from_raw(self.guidance)
    }

    /// The confidence plane's kind, `None` when the raw value is unknown.
    pub fn confidence_kind(&self) -> Option<ConfidenceKind> {
        ConfidenceKind::from_raw(self.confidence)
    }

    /// Values the payload must hold: `width × height` per plane (None for an unknown
    /// confidence kind).
    pub fn payload_len(&self) -> Option<usize> {
        let plane = self.width as usize * self.height as usize;
        self.confidence_kind().map(|k| plane * k.planes())
    }

    /// Whether the result was sent no later than its deadline.
    pub fn deadline_held(&self) -> bool {
        !self.status.contains(ResultStatus::DEADLINE_MISSED)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_fixed() {
        assert_eq!(core::mem::size_of::<StageTimings>(), 32);
        assert_eq!(core::mem::size_of::<ValidWindow>(), 16);
        assert_eq!(core::mem::size_of::<Registration>(), 24);
        // 7 stamps, 2 dims, f and T, window, 3 disparity bounds, 5 u32 fields, timings,
        // registration: no padding.
        assert_eq!(
            core::mem::size_of::<DisparityHeader>(),
            7 * 8 + 2 * 4 + 2 * 4 + 16 + 3 * 4 + 5 * 4 + 32 + 24
        );
        assert_eq!(core::mem::align_of::<DisparityHeader>(), 8);
    }

    #[test]
    fn status_bits_combine_and_name_themselves() {
        let mut s = ResultStatus::empty();
        s.insert(ResultStatus::PREFILL_ONLY);
        s.insert(ResultStatus::MISSING_LIDAR);
        assert!(s.contains(ResultStatus::PREFILL_ONLY));
        assert!(!s.contains(ResultStatus::CONVERGED_EARLY));
        assert_eq!(s.names().collect::<Vec<_>>(), ["prefill_only", "missing_lidar"]);
    }

    #[test]
    fn depth_follows_f_times_baseline_over_disparity() {
        let h = DisparityHeader { focal_px: 721.5377, baseline_m: 0.5327, ..Default::default() };
        let z = h.depth_m(38.44).unwrap();
        assert!((z - 10.0).abs() < 0.01, "{z}");
        assert_eq!(h.depth_m(0.0), None);
        assert_eq!(Guidance::from_raw(2), Some(Guidance::IpBasic));
        assert_eq!(Guidance::from_raw(9), None);
        assert!(h.deadline_held());
        let sized = DisparityHeader { width: 4, height: 3, ..Default::default() };
        assert_eq!(sized.payload_len(), Some(12));
        let with = DisparityHeader { confidence: ConfidenceKind::WithinOnePx as u32, ..sized };
        assert_eq!(
            (with.confidence_kind(), with.payload_len()),
            (Some(ConfidenceKind::WithinOnePx), Some(24))
        );
        assert_eq!(DisparityHeader { confidence: 7, ..sized }.payload_len(), None);
    }

    #[test]
    fn guidance_names_parse_back_and_match_serde() {
        let names: Vec<&str> = Guidance::ALL.iter().map(|g| g.name()).collect();
        assert_eq!(names, ["none", "naive", "ipbasic", "neural"]);
        for &g in Guidance::ALL {
            assert_eq!(g.name().parse::<Guidance>(), Ok(g));
            assert_eq!(toml::Value::try_from(g).unwrap().as_str(), Some(g.name()), "serde name");
        }
        let e = "IpBasic".parse::<Guidance>().unwrap_err();
        assert_eq!(e.to_string(), "`IpBasic` is not a guidance (none, naive, ipbasic, neural)");
    }
}
