//! The `[engine.local_match]` table, its sub-tables and their checks.

use super::{semi_global, NBITS};
use serde::{Deserialize, Serialize};

/// Whether and how the published answer is matched once more at full resolution.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::VariantNames,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case", parse_err_ty = String, parse_err_fn = unknown_method)]
pub enum LocalMatchMethod {
    /// The network's upsampled answer is published as it is.
    Off,
    /// 5x5 census, box aggregation, parabola sub-pixel fit (this module).
    Census,
    /// The default: the same costs (`semi_global.radius`, `semi_global.aggregation`), aggregated along four
    /// scan lines with SGM's smoothness penalties before the choice (the `semi_global` module). On the
    /// real KITTI frames it beats the census method by 1-5 Bad1 points (MODEL_CARD.md), for
    /// ~5x its time.
    #[default]
    SemiGlobal,
}

impl LocalMatchMethod {
    /// Its name in `graftd.toml` and on command lines (its serde name; `FromStr` parses it).
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// `FromStr`'s error: the names it knows.
fn unknown_method(s: &str) -> String {
    crate::not_one_of("local match", s, <LocalMatchMethod as strum::VariantNames>::VARIANTS)
}

/// The `[engine.local_match]` table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LocalMatchConfig {
    /// Which local match runs after upsampling (`off`: none).
    pub method: LocalMatchMethod,
    /// Candidates `round(D) - radius ..= round(D) + radius` (px).
    pub radius: usize,
    /// Side of the square the costs are summed over (odd, px).
    pub aggregation: usize,
    /// The least texture, the window's mean |horizontal grey step| (grey = R + G + B, 0..765;
    /// steps capped at 255), for the match to replace the answer: on a plain surface a local
    /// match follows shading and noise, and the network's answer is the better one.
    pub min_texture: f32,
    /// The `semi_global` method's search (`[engine.local_match.semi_global]`).
    pub semi_global: SemiGlobalConfig,
    /// Whether the LiDAR points judge the match ([`Arbitration`]).
    pub arbitration: Arbitration,
    /// When a match the check keeps rejecting rests (`[engine.local_match.rest]`).
    pub rest: RestConfig,
}

/// The `[engine.local_match.rest]` table: after `after_rejections` guided frames in a row whose
/// match the LiDAR check rejected, the match rests (its answer would be the network's anyway,
/// and its time goes to the network's steps), and one guided frame in `probe_every` runs it
/// again, in case the scene has changed. On the sim rig's frames the check rejects the
/// semi-global match on every frame (MODEL_CARD.md), on the real KITTI frames it keeps it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RestConfig {
    /// 0: the match never rests.
    pub after_rejections: u32,
    /// 1: every frame probes (the match never rests).
    pub probe_every: u32,
}

impl Default for RestConfig {
    fn default() -> Self {
        // A second of frames at 10 Hz between probes: a scene the match suits comes back to it
        // within a second.
        Self { after_rejections: 3, probe_every: 10 }
    }
}

/// The `[engine.local_match.semi_global]` table: the search of [`LocalMatchMethod::SemiGlobal`]
/// (no texture gate: the path costs carry plain surfaces, and the LiDAR check judges).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SemiGlobalConfig {
    /// Candidates `round(D) - radius ..= round(D) + radius` (px; at most 7).
    pub radius: usize,
    /// Side of the square the census costs are summed over before the paths (odd, px).
    pub aggregation: usize,
    /// SGM's P1 and P2 (Hirschmüller 2008): the price of a 1 px step between neighbours and of
    /// a larger one, in census bits per pixel of the aggregation window.
    pub small_step: f32,
    /// P2, see `small_step`.
    pub large_step: f32,
}

impl Default for SemiGlobalConfig {
    fn default() -> Self {
        // out/sgm prototype sweep (session 11, MODEL_CARD.md): radius 5 over 3 and 4 (KITTI
        // Bad1 -1.7 and -0.5 points), 8 and 64 over 2/16 .. 24/192; aggregation 5 or 7 equal.
        Self { radius: 5, aggregation: 5, small_step: 8.0, large_step: 64.0 }
    }
}

/// Whether the frame's LiDAR points decide between the network's answer and the match.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantArray,
    strum::VariantNames,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case", parse_err_ty = String, parse_err_fn = unknown_arbitration)]
pub enum Arbitration {
    /// The match is published only where it agrees with more of the frame's guiding LiDAR
    /// points (within 1 px) than the network's answer does; otherwise the network's answer is
    /// (a frame with fewer than [`MIN_GUIDE_POINTS`](super::MIN_GUIDE_POINTS) usable points keeps the match). On
    /// held-out sim the network wins, on the real KITTI frames the match does: the points say
    /// which, per frame.
    #[default]
    Lidar,
    /// The match is always published.
    Off,
}

impl Arbitration {
    /// Its name in `graftd.toml` and on command lines (its serde name; `FromStr` parses it).
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// `FromStr`'s error: the names it knows.
fn unknown_arbitration(s: &str) -> String {
    crate::not_one_of("arbitration", s, <Arbitration as strum::VariantNames>::VARIANTS)
}

impl Default for LocalMatchConfig {
    fn default() -> Self {
        // Measured on the two shared KITTI frames and 12 held-out sim frames
        // (scripts/local-match-sweep.sh, MODEL_CARD.md): radius 2 leaves KITTI Bad1 ~2 points
        // higher, 4 gains half a point for twice the lanes; aggregation 7 is worse, 11 about
        // equal to 9; without the texture gate sim Bad1 rises 6 points (plain rendered
        // surfaces), at 10 it does not, and KITTI keeps most of its gain.
        Self {
            method: LocalMatchMethod::SemiGlobal,
            radius: 3,
            aggregation: 9,
            min_texture: 10.0,
            semi_global: SemiGlobalConfig::default(),
            arbitration: Arbitration::default(),
            rest: RestConfig::default(),
        }
    }
}

/// Why a [`LocalMatchConfig`] was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LocalMatchConfigError {
    #[error("engine.local_match.radius must be within 1..={max}, got {0}", max = MAX_RADIUS)]
    /// `radius` is out of range.
    Radius(usize),
    #[error("engine.local_match.aggregation must be odd and within 1..={max}, got {0}", max = MAX_AGGREGATION)]
    /// `aggregation` is even or out of range.
    Aggregation(usize),
    #[error("engine.local_match.min_texture must be within 0..=255, got {0}")]
    /// `min_texture` is out of range.
    MinTexture(f32),
    #[error("engine.local_match.semi_global.radius must be within 1..={max}, got {0}", max = MAX_RADIUS)]
    /// `semi_global.radius` is out of range.
    SemiGlobalRadius(usize),
    #[error("engine.local_match.semi_global.aggregation must be odd and within 1..={max}, got {0}", max = MAX_AGGREGATION)]
    /// `semi_global.aggregation` is even or out of range.
    SemiGlobalAggregation(usize),
    #[error(
        "engine.local_match.semi_global: small_step ({small}) and large_step ({large}) must be \
         finite, 0 <= small_step <= large_step, and 4 paths of (24 + large_step) per window \
         pixel must fit the sums' 15 bits"
    )]
    /// The semi-global penalties are not finite, not ordered, or too large for the sums.
    SemiGlobalPenalties {
        /// `small_step`.
        small: f32,
        /// `large_step`.
        large: f32,
    },
    #[error("engine.local_match.rest.probe_every must be within 1..={max}, got {0}", max = MAX_PROBE_EVERY)]
    /// `rest.probe_every` is out of range.
    ProbeEvery(u32),
}

/// Frames between probes of a resting match, at most (a minute at 10 Hz).
pub(super) const MAX_PROBE_EVERY: u32 = 600;

pub(super) const MAX_RADIUS: usize = 7;
/// Every window sum is a u16: the texture's (steps capped at 255: 255 · 13² < 65536), the
/// rounding offsets' (OFFSET_ONE · 13²) and the costs' (NBITS · 13²).
pub(super) const MAX_AGGREGATION: usize = 13;

impl LocalMatchConfig {
    /// The search the method runs: `semi_global`'s radius and aggregation, without the texture
    /// gate, for [`LocalMatchMethod::SemiGlobal`]; the table's own otherwise.
    pub(super) fn search(&self) -> Self {
        match self.method {
            LocalMatchMethod::SemiGlobal => Self {
                radius: self.semi_global.radius,
                aggregation: self.semi_global.aggregation,
                min_texture: 0.0,
                ..*self
            },
            LocalMatchMethod::Off | LocalMatchMethod::Census => *self,
        }
    }

    /// Checks every setting; the first that is refused is the error.
    pub fn check(&self) -> Result<(), LocalMatchConfigError> {
        if !(1..=MAX_RADIUS).contains(&self.radius) {
            return Err(LocalMatchConfigError::Radius(self.radius));
        }
        if self.aggregation.is_multiple_of(2) || !(1..=MAX_AGGREGATION).contains(&self.aggregation) {
            return Err(LocalMatchConfigError::Aggregation(self.aggregation));
        }
        if !(0.0..=255.0).contains(&self.min_texture) {
            return Err(LocalMatchConfigError::MinTexture(self.min_texture));
        }
        let sg = &self.semi_global;
        if !(1..=MAX_RADIUS).contains(&sg.radius) {
            return Err(LocalMatchConfigError::SemiGlobalRadius(sg.radius));
        }
        if sg.aggregation.is_multiple_of(2) || !(1..=MAX_AGGREGATION).contains(&sg.aggregation) {
            return Err(LocalMatchConfigError::SemiGlobalAggregation(sg.aggregation));
        }
        if !semi_global::penalties_fit(sg) {
            return Err(LocalMatchConfigError::SemiGlobalPenalties {
                small: sg.small_step,
                large: sg.large_step,
            });
        }
        if !(1..=MAX_PROBE_EVERY).contains(&self.rest.probe_every) {
            return Err(LocalMatchConfigError::ProbeEvery(self.rest.probe_every));
        }
        Ok(())
    }
}
const _: () = assert!((NBITS as usize) * MAX_AGGREGATION * MAX_AGGREGATION <= i16::MAX as usize);

#[cfg(test)]
mod tests {
    use super::super::tests::census_config;
    use super::super::LocalMatcher;
    use super::*;

    #[test]
    fn names_parse_and_match_serde() {
        use strum::VariantArray;
        let names: Vec<&str> = LocalMatchMethod::VARIANTS.iter().map(|m| m.name()).collect();
        assert_eq!(names, ["off", "census", "semi_global"]);
        for &m in LocalMatchMethod::VARIANTS {
            assert_eq!(m.name().parse::<LocalMatchMethod>(), Ok(m));
            assert_eq!(serde_json::to_string(&m).unwrap(), format!("\"{}\"", m.name()));
        }
        let names: Vec<&str> = Arbitration::VARIANTS.iter().map(|a| a.name()).collect();
        assert_eq!(names, ["lidar", "off"]);
        for &a in Arbitration::VARIANTS {
            assert_eq!(a.name().parse::<Arbitration>(), Ok(a));
            assert_eq!(serde_json::to_string(&a).unwrap(), format!("\"{}\"", a.name()));
        }
        assert_eq!(
            "sgm".parse::<LocalMatchMethod>(),
            Err("local match `sgm` is not one of off, census, semi_global".into())
        );
        assert_eq!("x".parse::<Arbitration>(), Err("arbitration `x` is not one of lidar, off".into()));
    }

    #[test]
    fn the_config_is_checked() {
        let ok = census_config();
        assert_eq!(ok.check(), Ok(()));
        let bad = [
            LocalMatchConfig { radius: 0, ..ok },
            LocalMatchConfig { radius: MAX_RADIUS + 1, ..ok },
            LocalMatchConfig { aggregation: 8, ..ok },
            LocalMatchConfig { aggregation: MAX_AGGREGATION + 2, ..ok },
            LocalMatchConfig { min_texture: f32::NAN, ..ok },
            LocalMatchConfig { min_texture: -1.0, ..ok },
            LocalMatchConfig { semi_global: SemiGlobalConfig { radius: 0, ..ok.semi_global }, ..ok },
            LocalMatchConfig {
                semi_global: SemiGlobalConfig { radius: MAX_RADIUS + 1, ..ok.semi_global },
                ..ok
            },
            LocalMatchConfig { semi_global: SemiGlobalConfig { aggregation: 4, ..ok.semi_global }, ..ok },
            LocalMatchConfig {
                semi_global: SemiGlobalConfig { large_step: f32::INFINITY, ..ok.semi_global },
                ..ok
            },
        ];
        for config in bad {
            assert!(config.check().is_err(), "{config:?} passed");
            assert!(LocalMatcher::new(config, 16, 16).is_err());
        }
    }
}
