//! `graftd.toml`: the daemon's configuration, with documented defaults.
//!
//! Every field is optional; `graftd run` without `--config` uses the defaults below.

use super::registration::CheckMode;
use super::sync::MatchBy;
use graft_engine::{EngineConfig, EngineConfigError};
use graft_schemas::calib::{CalibrationConfig, KittiCalibError};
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
    #[error("invalid calibration")]
    Calibration(#[from] KittiCalibError),
    #[error("calibration: set kitti_file or inline, not both")]
    TwoCalibrations,
    #[error("{name} must be {low} and <= {MAX_MS} ms, got {value}")]
    OutOfRange { name: &'static str, value: f64, low: &'static str },
    #[error("sync.match_by.tolerance_ms must be >= 0, got {0}")]
    NegativeTolerance(f64),
    #[error(transparent)]
    Engine(#[from] EngineConfigError),
}

/// Largest duration setting (ms): one hour.
const MAX_MS: f64 = 3_600_000.0;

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
    pub registration: RegistrationConfig,
}

/// The LiDAR-camera registration check (`daemon::registration`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RegistrationConfig {
    /// `"on"` (default) or `"off"`.
    pub check: CheckMode,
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
    /// A part waiting longer than this after its capture stamp is dropped as `expired`.
    pub max_age_ms: f64,
    /// Stamps are `CLOCK_MONOTONIC` on this host: one later than now + this is rejected
    /// (`future_stamp`), as it would block the stream until time caught up with it.
    pub future_tolerance_ms: f64,
}

impl Default for SyncConfig {
    fn default() -> Self {
        Self {
            match_by: MatchBy::FrameId,
            lidar_wait_ms: 20.0,
            max_age_ms: 1000.0,
            future_tolerance_ms: 100.0,
        }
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
            (Some(_), Some(_)) => Err(ConfigError::TwoCalibrations),
            (Some(path), None) => Ok(Some(StereoCalibration::from_kitti_object_file(path)?)),
            (None, Some(inline)) => Ok(Some(inline.to_calibration()?)),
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

    /// Checks every value against its range (also after command-line overrides).
    pub fn check(&self) -> Result<(), ConfigError> {
        // Durations in ms: finite, and within an hour, so that no deadline or age sum can
        // overflow a u64 of nanoseconds.
        let in_range = |name: &'static str, value: f64, min_exclusive: bool| {
            let low_ok = if min_exclusive { value > 0.0 } else { value >= 0.0 };
            if value.is_finite() && low_ok && value <= MAX_MS {
                Ok(())
            } else {
                let low = if min_exclusive { "> 0" } else { ">= 0" };
                Err(ConfigError::OutOfRange { name, value, low })
            }
        };
        in_range("deadline.budget_ms", self.deadline.budget_ms, true)?;
        in_range("sync.lidar_wait_ms", self.sync.lidar_wait_ms, false)?;
        in_range("sync.max_age_ms", self.sync.max_age_ms, true)?;
        in_range("sync.future_tolerance_ms", self.sync.future_tolerance_ms, false)?;
        in_range("stats.interval_s (as ms)", self.stats.interval_s * 1e3, false)?;
        if let MatchBy::Stamp { tolerance_ms } = self.sync.match_by {
            if !tolerance_ms.is_finite() || tolerance_ms < 0.0 {
                return Err(ConfigError::NegativeTolerance(tolerance_ms));
            }
        }
        Ok(self.engine.check()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_pass_their_own_checks() {
        GraftdConfig::default().check().unwrap();
        assert_eq!(GraftdConfig::from_toml("").unwrap(), GraftdConfig::default());
    }

    /// Values that used to overflow the deadline sum or panic in `Duration::from_secs_f*`
    /// are one clear `ConfigError` naming the setting.
    #[test]
    fn hostile_numbers_are_rejected_by_name() {
        for (toml, name) in [
            ("[deadline]\nbudget_ms = 1e300", "deadline.budget_ms"),
            ("[deadline]\nbudget_ms = -1.0", "deadline.budget_ms"),
            ("[deadline]\nbudget_ms = nan", "deadline.budget_ms"),
            ("[sync]\nmax_age_ms = 0.0", "sync.max_age_ms"),
            ("[sync]\nfuture_tolerance_ms = inf", "sync.future_tolerance_ms"),
            ("[sync]\nlidar_wait_ms = 1e30", "sync.lidar_wait_ms"),
            ("[engine.policy]\nreserve_ms = inf", "policy.reserve_ms"),
            ("[engine.policy]\nmargin_sigmas = 1e30", "policy.margin_sigmas"),
            ("[engine]\nencoder_prior_ms = -5.0", "encoder_prior_ms"),
            ("[engine.local_match]\naggregation = 8", "local_match.aggregation"),
            ("[engine.local_match]\nmin_texture = nan", "local_match.min_texture"),
        ] {
            let err = GraftdConfig::from_toml(toml).unwrap_err();
            assert!(matches!(err, ConfigError::OutOfRange { .. } | ConfigError::Engine(_)), "{toml}: {err}");
            assert!(err.to_string().contains(name), "{toml}: {err}");
        }
    }

    #[test]
    fn the_registration_check_is_on_unless_turned_off() {
        assert_eq!(GraftdConfig::default().registration.check, CheckMode::On);
        let off = GraftdConfig::from_toml("[registration]\ncheck = \"off\"").unwrap();
        assert_eq!(off.registration.check, CheckMode::Off);
        let err = GraftdConfig::from_toml("[registration]\ncheck = \"maybe\"").unwrap_err();
        assert!(err.to_string().contains("maybe"), "{err}");
    }

    /// A command-line override is checked too (`Daemon::new` calls `check`).
    #[test]
    fn an_override_is_checked_like_the_file() {
        let mut config = GraftdConfig::default();
        config.deadline.budget_ms = f64::INFINITY;
        assert!(config.check().is_err());
    }
}
