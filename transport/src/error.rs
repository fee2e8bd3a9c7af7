//! Why a port could not be connected.

/// A port could not be connected to its service.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConnectError {
    #[error("invalid name `{name}`: {reason}")]
    InvalidName { name: String, reason: String },
    #[error("cannot create the iceoryx2 node: {0}")]
    Node(String),
    #[error(
        "service `{service}` exists with other wire types than this build's `{type_name}`: \
         the peer was built against another graft schema version"
    )]
    SchemaMismatch { service: String, type_name: String },
    #[error("cannot open service `{service}`: {reason}")]
    Service { service: String, reason: String },
    #[error("cannot create a {port} on `{service}`: {reason}")]
    Port { service: String, port: &'static str, reason: String },
    /// Another live graftd already publishes results on this prefix.
    #[error("graftd is already running on `{service}` (one result publisher per prefix): stop it, or use another prefix")]
    AlreadyRunning { service: String },
}
