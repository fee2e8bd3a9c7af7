//! What the node reports about itself: frames it could not use, `/diagnostics`, and the
//! clean-up of a dead graftd's iceoryx2 node.

use crate::rig::Rig;
use graft_bag::msg::Header;
use graft_client::schemas::Registration;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Frames the node could not use, by reason (logged once per reason, counted always).
#[derive(Default)]
pub(crate) struct Unusable(pub(crate) BTreeMap<String, u64>);

impl Unusable {
    pub(crate) fn count(&mut self, reason: String) {
        let n = self.0.entry(reason.clone()).or_insert(0);
        if *n == 0 {
            tracing::warn!("{reason} (counted from now on; the summary has the totals)");
        }
        *n += 1;
    }
}

/// `diagnostic_msgs/KeyValue`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct KeyValue {
    pub(crate) key: String,
    pub(crate) value: String,
}

/// `diagnostic_msgs/DiagnosticStatus` (`level`: OK 0, WARN 1, ERROR 2, STALE 3).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct DiagnosticStatus {
    pub(crate) level: u8,
    pub(crate) name: String,
    pub(crate) message: String,
    pub(crate) hardware_id: String,
    pub(crate) values: Vec<KeyValue>,
}

/// `diagnostic_msgs/DiagnosticArray`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct DiagnosticArray {
    pub(crate) header: Header,
    pub(crate) status: Vec<DiagnosticStatus>,
}

/// How often `/diagnostics` is published.
pub(crate) const DIAGNOSTICS_PERIOD: Duration = Duration::from_secs(1);

/// What happened since the last `/diagnostics` message.
pub(crate) struct Health {
    pub(crate) since: Instant,
    pub(crate) pairs: u64,
    pub(crate) results: u64,
    /// Iterations of each result (capacity kept from one period to the next).
    pub(crate) iterations: Vec<u32>,
    pub(crate) deadline_missed: u64,
    pub(crate) unguided: u64,
    pub(crate) dropped_before: u64,
    pub(crate) last_result: Option<Instant>,
    /// graftd's registration check, as the last result carried it.
    pub(crate) registration: Registration,
}

impl Health {
    pub(crate) fn new() -> Self {
        Self {
            since: Instant::now(),
            pairs: 0,
            results: 0,
            iterations: Vec::with_capacity(64),
            deadline_missed: 0,
            unguided: 0,
            dropped_before: 0,
            last_result: None,
            registration: Registration::default(),
        }
    }

    /// The period's DiagnosticStatus, then a fresh period. `graftd_running`: a graftd
    /// publishes results on the prefix.
    pub(crate) fn report(
        &mut self,
        graftd_running: bool,
        rig: &Rig,
        unusable: &Unusable,
    ) -> DiagnosticStatus {
        let seconds = self.since.elapsed().as_secs_f64().max(1e-3);
        self.iterations.sort_unstable();
        let p50 = self.iterations.get(self.iterations.len() / 2).map_or("-".to_string(), |i| i.to_string());
        let dropped: u64 = unusable.0.values().sum();
        let new_drops = dropped - self.dropped_before;
        let (level, message) = if !graftd_running {
            (2, "graftd is not running: no results".to_string())
        } else if rig.calibration.is_none() {
            (1, "waiting for both camera_infos".to_string())
        } else if self.pairs > 0 && self.results == 0 {
            (1, "image pairs in, no results out".to_string())
        } else if self.deadline_missed > 0 || new_drops > 0 {
            (1, format!("{} deadline misses, {new_drops} frames dropped", self.deadline_missed))
        } else if let Some(warning) = graft_bag::convert::registration_warning(&self.registration) {
            (1, warning)
        } else {
            (0, "ok".to_string())
        };
        let kv = |key: &str, value: String| KeyValue { key: key.into(), value };
        let mut values = vec![
            kv("image pairs per s", format!("{:.2}", self.pairs as f64 / seconds)),
            kv("results per s", format!("{:.2}", self.results as f64 / seconds)),
            kv("iterations p50", p50),
            kv("deadline misses", self.deadline_missed.to_string()),
            kv("unguided (no LiDAR scan)", self.unguided.to_string()),
            kv("graftd", if graftd_running { "running" } else { "not running" }.into()),
            kv(
                "last result age s",
                self.last_result.map_or("-".to_string(), |t| format!("{:.2}", t.elapsed().as_secs_f64())),
            ),
            kv(
                "calibration",
                rig.calibration.as_ref().map_or("none yet".to_string(), |c| {
                    format!("f {:.3} px, baseline {:.4} m", c.focal_px(), c.baseline_m())
                }),
            ),
        ];
        let r = &self.registration;
        values.push(kv("registration", r.verdict().map_or("unknown", |v| v.name()).into()));
        values.push(kv("registration score", format!("{:.2}", r.score)));
        values.push(kv("registration best alternative", format!("{:.2}", r.alternative_score)));
        values.extend(unusable.0.iter().map(|(reason, n)| kv(&format!("dropped: {reason}"), n.to_string())));
        self.since = Instant::now();
        (self.pairs, self.results, self.deadline_missed, self.unguided) = (0, 0, 0, 0);
        self.iterations.clear();
        self.dropped_before = dropped;
        DiagnosticStatus {
            level,
            name: "graft-ros2: stereo depth".into(),
            message,
            hardware_id: "graftd".into(),
            values,
        }
    }
}

/// Removes the stale resources of the domain's dead iceoryx2 nodes (a killed graftd's).
pub(crate) fn remove_dead_nodes(config: &iceoryx2::config::Config) {
    use iceoryx2::prelude::{ipc, CallbackProgression, Node as IoxNode, NodeState};
    let mut dead = Vec::new();
    let listed = IoxNode::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::debug!("listing the iceoryx2 nodes: {e:?}");
    }
    for view in dead {
        if let Err(e) = view.blocking_remove_stale_resources(Duration::from_millis(100)) {
            tracing::warn!("removing a dead iceoryx2 node's resources: {e:?}");
        } else {
            tracing::warn!("a dead peer's iceoryx2 resources were removed (graftd killed?)");
        }
    }
}

/// Wall-clock time (ROS stamps diagnostics with the system clock).
pub(crate) fn ros_now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}
