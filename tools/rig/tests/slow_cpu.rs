//! `graft-slow-cpu`, the emulated slower machine the benches use (`graft_rig::slow_cpu`): it runs
//! the command on what its duty-cycle threads leave and passes the command's exit status on.

use std::process::Command;

fn slow_cpu(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_graft-slow-cpu")).args(args).output().expect("graft-slow-cpu runs")
}

#[test]
fn the_commands_exit_status_comes_back_or_the_missing_privilege_is_named() {
    let ok = slow_cpu(&["--share-left", "0.5", "--", "sh", "-c", "exit 0"]);
    let failed = slow_cpu(&["--share-left", "0.5", "--", "sh", "-c", "exit 7"]);
    let stderr = String::from_utf8_lossy(&ok.stderr);
    if stderr.contains("CAP_SYS_NICE") {
        // Not root here: the emulation cannot start, and says why instead of running slowly.
        assert!(!ok.status.success() && !failed.status.success(), "{stderr}");
        return;
    }
    assert!(ok.status.success(), "{stderr}");
    assert!(stderr.contains("50 % of each core left"), "{stderr}");
    assert_eq!(failed.status.code(), Some(7), "{}", String::from_utf8_lossy(&failed.stderr));
}

#[test]
fn a_share_outside_zero_to_one_is_refused_before_anything_runs() {
    for share in ["0", "1", "1.5", "-0.2"] {
        let out = slow_cpu(&[&format!("--share-left={share}"), "--", "sh", "-c", "echo ran"]);
        assert!(!out.status.success(), "share {share}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("share_left must be in (0, 1)"),
            "share {share}"
        );
        assert!(out.stdout.is_empty(), "share {share}: the command must not run");
    }
}
