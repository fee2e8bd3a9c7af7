//! graftd's side of the LiDAR-camera registration check (`graft_engine::registration`): which
//! frames it scores, what every result carries, and the one log line that says what it found.

use graft_engine::registration::{Candidate, RegistrationCheck, RegistrationReport, Verdict};
use graft_schemas::{FrameLayout, LidarPoint, Registration, StereoCalibration};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Whether graftd checks the registration (`[registration] check` in graftd.toml).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CheckMode {
    /// Score the first guided frames after each calibration (a few ms each, after their
    /// result is sent), then nothing more.
    #[default]
    On,
    /// Never: results carry `unchecked`.
    Off,
}

/// The check, the registration results carry, and whether its verdict was logged.
pub struct RegistrationWatch {
    check: Option<RegistrationCheck>,
    current: Registration,
    captured: bool,
}

impl RegistrationWatch {
    pub fn new(mode: CheckMode) -> Self {
        Self {
            check: (mode == CheckMode::On).then(RegistrationCheck::new),
            current: Registration::default(),
            captured: false,
        }
    }

    /// What results carry now.
    pub fn current(&self) -> Registration {
        self.current
    }

    /// A new calibration: the old verdict no longer holds.
    pub fn calibration_changed(&mut self) {
        if let Some(check) = &mut self.check {
            check.reset();
        }
        self.current = Registration::default();
        self.captured = false;
    }

    /// Copies one frame for scoring, if the check still wants one (before the samples go).
    pub fn capture(
        &mut self,
        left: (&FrameLayout, &[u8]),
        right: (&FrameLayout, &[u8]),
        scan: &[LidarPoint],
        calibration: &StereoCalibration,
    ) {
        if let Some(check) = self.check.as_mut().filter(|c| c.wants_frame()) {
            check.capture(left, right, scan, calibration);
            self.captured = true;
        }
    }

    /// Scores the captured frame (after its result is sent); logs the verdict once it is in.
    pub fn evaluate(&mut self) {
        let Some(check) = self.check.as_mut().filter(|_| std::mem::take(&mut self.captured)) else { return };
        let start = Instant::now();
        let report = check.evaluate();
        tracing::debug!(
            frames = report.frames,
            score = report.score,
            ms = start.elapsed().as_secs_f64() * 1e3,
            "registration check scored a frame"
        );
        self.current = report.to_wire();
        if report.verdict != Verdict::Pending {
            log_verdict(&report);
        }
    }
}

fn log_verdict(r: &RegistrationReport) {
    let alternative = r.best_alternative.map_or(0.0, |(_, s)| s);
    let (score, points) = (format_args!("{:.2}", r.score), r.points);
    match r.verdict {
        Verdict::Pending => {}
        Verdict::Agrees => tracing::info!(
            %score,
            best_alternative = format_args!("{alternative:.2}"),
            points,
            "LiDAR registration checked: the LiDAR lands where the images put it"
        ),
        Verdict::Inconclusive => tracing::info!(
            points,
            "LiDAR registration check inconclusive: too few textured LiDAR points in the image"
        ),
        Verdict::Poor => tracing::warn!(
            %score,
            points,
            "the LiDAR agrees poorly with the images' stereo match (score {score}; about 0.23 by chance, \
             0.7-0.8 on registered KITTI frames), and no reading tried does better: check the \
             calibration (focal length, baseline, LiDAR extrinsic)"
        ),
        Verdict::RectifiedFrameBetter => tracing::warn!(
            %score,
            rectified_frame = format_args!("{alternative:.2}"),
            points,
            "the LiDAR agrees better with the images when its transform is read as reaching the \
             camera's rectified frame ({alternative:.2} vs {score} as configured): the rectifying \
             rotation and the left camera's offset look applied twice, as when a converter's tf \
             already gives the rectified frame; replay or run with --camera-frame rectified \
             (graft-bag, graft-ros2), or fix the calibration. graftd keeps the calibration it was given"
        ),
        Verdict::ShiftBetter { dx, dy } => {
            debug_assert!(matches!(r.best_alternative, Some((Candidate::Shifted { .. }, _))));
            tracing::warn!(
                %score,
                moved = format_args!("{alternative:.2}"),
                dx,
                dy,
                points,
                "the LiDAR lands about ({dx}, {dy}) px from where the images put it ({alternative:.2} \
                 moved vs {score} as configured): check the LiDAR-camera extrinsic. graftd keeps the \
                 calibration it was given"
            )
        }
    }
}
