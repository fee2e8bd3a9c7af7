//! Why a port could not be connected.

use std::sync::Arc;

/// The underlying error (iceoryx2's, mostly), kept as the `source` of graft's errors.
pub type Cause = Arc<dyn std::error::Error + Send + Sync + 'static>;

/// Wraps an error as a [`Cause`].
pub fn cause(e: impl std::error::Error + Send + Sync + 'static) -> Cause {
    Arc::new(e)
}

/// Shows an error with its chain of sources, `outer: inner: innermost`, for log lines (the
/// errors' own `Display` says only what failed, so the chain is printed once, not twice).
pub struct ErrorChain<'a>(pub &'a (dyn std::error::Error + 'static));

impl std::fmt::Display for ErrorChain<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)?;
        let mut source = self.0.source();
        while let Some(e) = source {
            write!(f, ": {e}")?;
            source = e.source();
        }
        Ok(())
    }
}

/// A port could not be connected to its service.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ConnectError {
    /// The name is not a valid iceoryx2 service or node name.
    #[error("invalid name `{name}`")]
    InvalidName {
        /// The name as given.
        name: String,
        /// iceoryx2's reason.
        #[source]
        source: Cause,
    },
    /// The iceoryx2 node could not be created.
    #[error("cannot create the iceoryx2 node")]
    Node(#[source] Cause),
    /// The service exists with other payload or header types (iceoryx2's `IncompatibleTypes`).
    #[error(
        "service `{service}` exists with other wire types than this build's `{type_name}`: \
         the peer was built against another graft schema version"
    )]
    SchemaMismatch {
        /// The service's name.
        service: String,
        /// This build's iceoryx2 type name of the header (or payload), e.g. `graft.CameraFrameHeader.v2`.
        type_name: String,
    },
    /// The service could not be opened or created for another reason (settings, permissions, ...).
    #[error("cannot open service `{service}`")]
    Service {
        /// The service's name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: Cause,
    },
    /// The service is open but a port on it could not be created (e.g. all publisher slots taken).
    #[error("cannot create a {port} on `{service}`")]
    Port {
        /// The service's name.
        service: String,
        /// The kind of port: `"publisher"`, `"subscriber"`, `"notifier"`, `"listener"`.
        port: &'static str,
        /// iceoryx2's reason.
        #[source]
        source: Cause,
    },
    /// Another live graftd already publishes results on this prefix.
    #[error("graftd is already running on `{service}` (one result publisher per prefix): stop it, or use another prefix")]
    AlreadyRunning {
        /// The disparity service's name.
        service: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chain_shows_each_cause_once() {
        let io = std::io::Error::other("no space left");
        let e = ConnectError::Port { service: "graft/x".into(), port: "publisher", source: cause(io) };
        assert_eq!(e.to_string(), "cannot create a publisher on `graft/x`");
        assert_eq!(ErrorChain(&e).to_string(), "cannot create a publisher on `graft/x`: no space left");
    }
}
