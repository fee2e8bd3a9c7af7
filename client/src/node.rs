//! The iceoryx2 node every graft port lives on.

use crate::error::ConnectError;
use graft_schemas::{Limits, ServiceNames};
use iceoryx2::config::Config;
use iceoryx2::prelude::*;

/// An iceoryx2 node plus the names and limits of one graft deployment.
pub struct GraftNode {
    pub(crate) node: Node<ipc::Service>,
    pub(crate) names: ServiceNames,
    pub(crate) limits: Limits,
}

/// Builds a [`GraftNode`].
#[derive(Debug, Clone)]
pub struct GraftNodeBuilder {
    name: Option<String>,
    prefix: String,
    shm_prefix: Option<String>,
    limits: Limits,
    dead_node_cleanup: DeadNodeCleanup,
}

/// Whether this process cleans up the resources of dead iceoryx2 nodes (crashed peers) when
/// its node is created and dropped, as iceoryx2 does by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeadNodeCleanup {
    /// iceoryx2's default: on creation and on destruction of this node.
    #[default]
    OnCreationAndDrop,
    /// Never by this process (tests use it to check that graftd cleans up by itself).
    Off,
}

impl GraftNode {
    /// A builder with the defaults: prefix `"graft"`, iceoryx2's own shm prefix,
    /// [`Limits::DEFAULT`], dead-node cleanup on.
    pub fn builder() -> GraftNodeBuilder {
        GraftNodeBuilder {
            name: None,
            prefix: ServiceNames::DEFAULT_PREFIX.to_string(),
            shm_prefix: None,
            dead_node_cleanup: DeadNodeCleanup::default(),
            limits: Limits::DEFAULT,
        }
    }

    /// The service names this node's ports use.
    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    /// The limits this node's ports validate against.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The underlying iceoryx2 node (for attaching ports to your own WaitSet).
    pub fn iceoryx2(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Removes the resources of nodes whose process died (e.g. a SIGKILLed producer), so their
    /// port slots are free again. Returns how many were cleaned.
    pub fn cleanup_dead_nodes(&self) -> usize {
        self.node.try_cleanup_dead_nodes().cleanups as usize
    }
}

impl GraftNodeBuilder {
    /// Node name shown by `iox2 node list` (e.g. `"left-camera-driver"`).
    pub fn name(mut self, name: impl Into<String>) -> Self {
        self.name = Some(name.into());
        self
    }

    /// Prefix of every graft service name (default `"graft"`).
    pub fn prefix(mut self, prefix: impl Into<String>) -> Self {
        self.prefix = prefix.into();
        self
    }

    /// Prefix of iceoryx2's files in `/dev/shm` and `/tmp/iceoryx2` (default iceoryx2's own).
    /// Peers only see each other with the same value; tests use a unique one each.
    pub fn shm_prefix(mut self, prefix: impl Into<String>) -> Self {
        self.shm_prefix = Some(prefix.into());
        self
    }

    /// Whether this process cleans up after dead peers (default: iceoryx2's, yes).
    pub fn dead_node_cleanup(mut self, cleanup: DeadNodeCleanup) -> Self {
        self.dead_node_cleanup = cleanup;
        self
    }

    /// Size limits to validate against (default [`Limits::DEFAULT`]).
    pub fn limits(mut self, limits: Limits) -> Self {
        self.limits = limits;
        self
    }

    /// Creates the iceoryx2 node (configured in code, no config file read).
    pub fn create(self) -> Result<GraftNode, ConnectError> {
        let mut config = iceoryx2_config(self.shm_prefix.as_deref())?;
        let cleanup = self.dead_node_cleanup == DeadNodeCleanup::OnCreationAndDrop;
        config.global.node.cleanup_dead_nodes_on_creation = cleanup;
        config.global.node.cleanup_dead_nodes_on_destruction = cleanup;
        let mut builder = NodeBuilder::new().config(&config);
        if let Some(name) = &self.name {
            let node_name = NodeName::new(name).map_err(|e| ConnectError::InvalidName {
                name: name.clone(),
                source: graft_schemas::transport::cause(e),
            })?;
            builder = builder.name(&node_name);
        }
        let node = builder
            .create::<ipc::Service>()
            .map_err(|e| ConnectError::Node(graft_schemas::transport::cause(e)))?;
        Ok(GraftNode { node, names: ServiceNames::new(self.prefix), limits: self.limits })
    }
}

/// iceoryx2's configuration built in code, so no process warns about a missing config file.
pub(crate) fn iceoryx2_config(shm_prefix: Option<&str>) -> Result<Config, ConnectError> {
    let mut config = Config::default();
    if let Some(prefix) = shm_prefix {
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| ConnectError::InvalidName {
            name: prefix.to_string(),
            source: graft_schemas::transport::cause(e),
        })?;
    }
    Ok(config)
}
