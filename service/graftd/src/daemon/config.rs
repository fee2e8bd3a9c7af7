//! `graftd.toml`: the daemon's configuration, with documented defaults.
//!
//! Every field is optional; `graftd run` without `--config` uses the defaults below.

use super::sync::MatchBy;
use graft_engine::engine::EngineConfig;
use graft_schemas::calib::CalibrationConfig;
use graft_schemas::{Limits, StereoCalibration};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Why the configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: {reason}")]
    Parse { path: String, reason: String },
    #[error("invalid calibration: {0}")]
    Calibration(String),
    #[error("invalid setting: {0}")]
    Invalid(String),
}

/// The whole file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraftdConfig {
    pub service: ServiceConfig,
    pub engine: EngineConfig,
    pub deadline: DeadlineConfig,
    pub sync: SyncConfig,
    pub limits: LimitsConfig,
    pub calibration: CalibrationSource,
    pub stats: StatsConfig,
}

/// Where graftd's services live.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceConfig {
    /// Prefix of every service name.
    pub prefix: String,
    /// iceoryx2 file prefix (its "domain"); peers must use the same. `None`: iceoryx2's default.
    pub shm_prefix: Option<String>,
    /// Node name shown by `iox2 node list`.
    pub node_name: String,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self { prefix: "graft".into(), shm_prefix: None, node_name: "graftd".into() }
    }
}

/// Per-frame deadlines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeadlineConfig {
    /// Budget from "frame set complete" to "result sent", used when the frame header carries
    /// no absolute deadline.
    pub budget_ms: f64,
}

impl Default for DeadlineConfig {
    fn default() -> Self {
        Self { budget_ms: 100.0 }
    }
}

/// How left, right and LiDAR are matched.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyncConfig {
    /// `{ mode = "frame-id" }` or `{ mode = "stamp", tolerance_ms = 5.0 }`.
    pub match_by: MatchBy,
    /// How long a complete image pair waits for its scan before running unguided.
    pub lidar_wait_ms: f64,
}

impl Default for SyncConfig {
    fn default() -> Self {
        Self { match_by: MatchBy::FrameId, lidar_wait_ms: 20.0 }
    }
}

/// Hard limits on input sizes (both sides validate; see `graft_schemas::Limits`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LimitsConfig {
    pub max_width: u32,
    pub max_height: u32,
    pub max_points: u32,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        let l = Limits::DEFAULT;
        Self { max_width: l.max_width, max_height: l.max_height, max_points: l.max_points }
    }
}

impl LimitsConfig {
    pub fn limits(&self) -> Limits {
        Limits { max_width: self.max_width, max_height: self.max_height, max_points: self.max_points }
    }
}

/// Where the rig calibration comes from before (or instead of) the calibration service.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationSource {
    /// A KITTI object-format `calib/*.txt`.
    pub kitti_file: Option<PathBuf>,
    /// Inline matrices (KITTI names, row-major).
    pub inline: Option<CalibrationConfig>,
}

impl CalibrationSource {
    /// The configured calibration, if any (the service may still replace it at run time).
    pub fn load(&self) -> Result<Option<StereoCalibration>, ConfigError> {
        match (&self.kitti_file, &self.inline) {
            (Some(_), Some(_)) => {
                Err(ConfigError::Invalid("calibration: set kitti_file or inline, not both".into()))
            }
            (Some(path), None) => StereoCalibration::from_kitti_object_file(path)
                .map(Some)
                .map_err(|e| ConfigError::Calibration(e.to_string())),
            (None, Some(inline)) => {
                inline.to_calibration().map(Some).map_err(|e| ConfigError::Calibration(e.to_string()))
            }
            (None, None) => Ok(None),
        }
    }
}

/// The periodic stats line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StatsConfig {
    /// Seconds between stats lines; 0 disables them.
    pub interval_s: f64,
}

impl Default for StatsConfig {
    fn default() -> Self {
        Self { interval_s: 5.0 }
    }
}

impl GraftdConfig {
    /// Reads a TOML file.
    pub fn from_file(path: impl AsRef<std::path::Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Io { path: path.display().to_string(), source })?;
        Self::from_toml(&text).map_err(|e| match e {
            ConfigError::Parse { reason, .. } => {
                ConfigError::Parse { path: path.display().to_string(), reason }
            }
            other => other,
        })
    }

    /// Parses TOML text.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { path: "<config>".into(), reason: e.to_string() })?;
        config.check()?;
        Ok(config)
    }

    fn check(&self) -> Result<(), ConfigError> {
        if !self.deadline.budget_ms.is_finite() || self.deadline.budget_ms <= 0.0 {
            return Err(ConfigError::Invalid(format!(
                "deadline.budget_ms must be positive, got {}",
                self.deadline.budget_ms
            )));
        }
        if !self.sync.lidar_wait_ms.is_finite() || self.sync.lidar_wait_ms < 0.0 {
            return Err(ConfigError::Invalid("sync.lidar_wait_ms must be >= 0".into()));
        }
        if let MatchBy::Stamp { tolerance_ms } = self.sync.match_by {
            if !tolerance_ms.is_finite() || tolerance_ms < 0.0 {
                return Err(ConfigError::Invalid("sync.match_by.tolerance_ms must be >= 0".into()));
            }
        }
        self.engine.check().map_err(ConfigError::Invalid)
    }
}
