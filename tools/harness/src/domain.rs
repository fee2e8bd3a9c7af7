//! A private iceoryx2 domain per test.

pub use graft_client::testing::ShmDomain;

/// Removes the domain's management segment and panics with what else it left in `/dev/shm`
/// or `/tmp/iceoryx2`. Call once no process using the domain is alive.
pub fn assert_no_leftovers(domain: ShmDomain) {
    let left = domain.finish();
    assert!(left.is_empty(), "shared-memory files left behind: {left:?}");
}
