//! Where the shipped models are found, so that an installed `graftd` (`cargo install`, or the
//! binary copied elsewhere) runs without a config naming them. A model folder `NAME` (e.g.
//! `default`, `prefill`) is looked for, first hit wins:
//!
//! 1. `$GRAFT_MODEL_DIR/NAME` when the variable is set;
//! 2. next to the running binary: `<bin>/models/NAME`, then `<bin>/../share/graft/models/NAME`;
//! 3. the repository the binary was built from: `<repo>/models/NAME`.
//!
//! A folder counts when it holds `model.json` or `prefill.json`. When none does, the
//! repository path is returned, so that the error that follows names where it looked last.

use std::path::{Path, PathBuf};

/// The environment variable of step 1.
pub const MODEL_DIR_VAR: &str = "GRAFT_MODEL_DIR";

/// The folder of model `name` for this process (see the module documentation).
pub fn find(name: &str) -> PathBuf {
    let env = std::env::var_os(MODEL_DIR_VAR).map(PathBuf::from);
    let exe = std::env::current_exe().ok().and_then(|p| p.parent().map(Path::to_path_buf));
    find_in(name, env.as_deref(), exe.as_deref())
}

/// [`find`] with the environment and the binary's folder given.
pub fn find_in(name: &str, env: Option<&Path>, exe_dir: Option<&Path>) -> PathBuf {
    let repo = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models")).join(name);
    let mut candidates = Vec::new();
    if let Some(dir) = env {
        candidates.push(dir.join(name));
    }
    if let Some(bin) = exe_dir {
        candidates.push(bin.join("models").join(name));
        candidates.push(bin.join("../share/graft/models").join(name));
    }
    candidates.push(repo.clone());
    let is_model = |dir: &Path| dir.join("model.json").is_file() || dir.join("prefill.json").is_file();
    candidates.into_iter().find(|dir| is_model(dir)).unwrap_or(repo)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model_in(root: &Path, name: &str) -> PathBuf {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("model.json"), "{}").unwrap();
        dir
    }

    #[test]
    fn the_environment_wins_then_the_binary_then_the_repository() {
        let root = std::env::temp_dir().join(format!("graft-models-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let (env, bin) = (root.join("env"), root.join("bin"));
        std::fs::create_dir_all(&bin).unwrap();
        let repo_default = find_in("default", None, None);
        assert!(repo_default.join("model.json").is_file(), "{}", repo_default.display());

        let beside = model_in(&bin.join("models"), "default");
        assert_eq!(find_in("default", Some(&env), Some(&bin)), beside, "env set but empty: next");
        let shared = model_in(&root.join("share/graft/models"), "prefill");
        assert_eq!(
            find_in("prefill", None, Some(&bin)).canonicalize().unwrap(),
            shared.canonicalize().unwrap()
        );
        let from_env = model_in(&env, "default");
        assert_eq!(find_in("default", Some(&env), Some(&bin)), from_env);
        // Nowhere: the repository path, for the error message.
        assert_eq!(
            find_in("no-such-model", Some(&env), Some(&bin)),
            repo_default.with_file_name("no-such-model")
        );
        let _ = std::fs::remove_dir_all(&root);
    }
}
