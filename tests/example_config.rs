//! `examples/graftd.toml` documents every key at its default: it must stay what graftd
//! actually runs with.

mod common;

use std::process::Command;

/// Keys whose default depends on where graftd runs (found at start), commented out in the
/// example with the search order instead.
const LOCATION_DEPENDENT: [&str; 2] = ["model_dir", "prefill_model"];

fn print_config(config: Option<&std::path::Path>) -> toml::Table {
    let mut cmd = Command::new(common::workspace_bin("graftd"));
    cmd.arg("print-config");
    if let Some(path) = config {
        cmd.arg("--config").arg(path);
    }
    let out = cmd.output().expect("graftd print-config runs");
    assert!(out.status.success(), "graftd print-config failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().parse().expect("print-config prints TOML")
}

fn example() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/graftd.toml")
}

#[test]
fn the_example_config_lists_every_key_at_its_default() {
    let mut defaults = print_config(None);
    let engine = defaults.get_mut("engine").and_then(|e| e.as_table_mut()).expect("an [engine] table");
    for key in LOCATION_DEPENDENT {
        assert!(engine.remove(key).is_some(), "print-config no longer prints engine.{key}: update this test");
    }
    let text = std::fs::read_to_string(example()).unwrap();
    let documented: toml::Table = text.parse().expect("the example is TOML");
    assert_eq!(documented, defaults, "examples/graftd.toml differs from `graftd print-config`");
    for key in LOCATION_DEPENDENT {
        assert!(text.contains(&format!("# {key} = ")), "the example does not document engine.{key}");
    }
}

#[test]
fn graftd_loads_the_example_config_as_its_defaults() {
    assert_eq!(print_config(Some(&example())), print_config(None));
}
