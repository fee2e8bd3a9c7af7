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
    #[error("invalid name `{name}`")]
    InvalidName {
        name: String,
        #[source]
        source: Cause,
    },
    #[error("cannot create the iceoryx2 node")]
    Node(#[source] Cause),
    #[error(
        "service `{service}` exists with other wire types than this build's `{type_name}`: \
         the peer was built against another graft schema version"
    )]
    SchemaMismatch { service: String, type_name: String },
    #[error("cannot open service `{service}`")]
    Service {
        service: String,
        #[source]
        source: Cause,
    },
    #[error("cannot create a {port} on `{service}`")]
    Port {
        service: String,
        port: &'static str,
        #[source]
        source: Cause,
    },
    /// Another live graftd already publishes results on this prefix.
    #[error("graftd is already running on `{service}` (one result publisher per prefix): stop it, or use another prefix")]
    AlreadyRunning { service: String },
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
