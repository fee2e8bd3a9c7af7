//! The ROS 2 side's plumbing: topic names, QoS, subscriptions and publishers.

use crate::cli::Reliability;
use anyhow::Result;
use ros2_client::{
    qos::{Durability, History, WhenFull},
    MessageTypeName, Name, Node, Publisher, QosProfile, Subscription,
};

/// A topic name resolved against the node's namespace (a relative name lands under it), as an
/// absolute name split the way ros2-client takes it: `/a/b/c` → namespace `/a/b`, base `c`.
/// Resolved here because ros2-client 0.12 joins a relative name to the root namespace as
/// `rt//name`, which no ROS 2 peer matches.
pub(crate) fn ros_name(topic: &str, namespace: &str) -> Result<Name> {
    let full = if topic.starts_with('/') {
        topic.to_string()
    } else {
        format!("{}/{topic}", namespace.trim_end_matches('/'))
    };
    let (namespace, base) = match full.rsplit_once('/') {
        Some(("", base)) => ("/", base),
        Some((namespace, base)) => (namespace, base),
        None => ("/", full.as_str()),
    };
    Name::new(namespace, base).map_err(|e| anyhow::anyhow!("`{topic}` is not a ROS 2 topic name: {e:?}"))
}

/// A volatile keep-last QoS of `reliability` and `depth`.
pub(crate) fn qos(reliability: Reliability, depth: usize) -> QosProfile {
    let base = QosProfile::subscription_default().durability(Durability::Volatile);
    let base = match reliability {
        Reliability::BestEffort => base.reliability_best_effort(),
        Reliability::Reliable => base.reliability_reliable(WhenFull::DEFAULT),
    };
    base.history(History::KeepLast { depth: depth.max(1) })
}
/// `/tf`: reliable, volatile, a deep history (as tf2's broadcaster and listener use it).
pub(crate) const TF_QOS: QosProfile = QosProfile::subscription_default()
    .reliability_reliable(WhenFull::DEFAULT)
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 100 });
/// `/tf_static`: latched (transient local, reliable), as tf2's static broadcaster writes it.
pub(crate) const TF_STATIC_QOS: QosProfile = QosProfile::subscription_default()
    .reliability_reliable(WhenFull::DEFAULT)
    .durability(Durability::TransientLocal)
    .history(History::KeepLast { depth: 100 });

pub(crate) fn subscribe<M: 'static>(
    node: &mut Node,
    topic: &str,
    kind: (&str, &str),
    qos: QosProfile,
) -> Result<Subscription<M>> {
    let t = node
        .create_topic(&ros_name(topic, node.namespace())?, MessageTypeName::new(kind.0, kind.1), &qos)
        .map_err(|e| anyhow::anyhow!("topic {topic}: {e:?}"))?;
    node.create_subscription(&t, Some(qos)).map_err(|e| anyhow::anyhow!("subscribing to {topic}: {e:?}"))
}

pub(crate) fn advertise<M: serde::Serialize>(
    node: &mut Node,
    topic: &str,
    kind: (&str, &str),
    qos: QosProfile,
) -> Result<Publisher<M>> {
    let t = node
        .create_topic(&ros_name(topic, node.namespace())?, MessageTypeName::new(kind.0, kind.1), &qos)
        .map_err(|e| anyhow::anyhow!("topic {topic}: {e:?}"))?;
    node.create_publisher(&t, Some(qos)).map_err(|e| anyhow::anyhow!("publishing {topic}: {e:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2_client::NodeName;

    #[test]
    fn topic_names_resolve_under_the_namespace_as_ros_2_does() {
        let dds = |topic: &str, namespace: &str| {
            let node = NodeName::new("/", "graft").unwrap();
            ros_name(topic, namespace).unwrap().to_dds_name("rt", &node, "")
        };
        assert_eq!(dds("left/image_rect", "/"), "rt/left/image_rect");
        assert_eq!(dds("disparity", "/"), "rt/disparity");
        assert_eq!(dds("disparity", "/stereo"), "rt/stereo/disparity");
        assert_eq!(dds("/tf_static", "/stereo"), "rt/tf_static");
        assert!(ros_name("left//image", "/").is_err());
    }
}
