//! ONNX Runtime, loaded at run time (ort's `load-dynamic`), and the process-wide environment.
//!
//! ONNX Runtime allows exactly one environment per process (a second `build()` fails even
//! after the first is dropped), so every session in graft is created from [`environment`].

use ort::environment::Environment;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// File name of the ONNX Runtime shared library.
pub const LIBRARY_NAME: &str = "libonnxruntime.so.1";

/// The script that provisions the library into the repository's `.ort/lib`.
pub const SETUP_SCRIPT: &str = "scripts/fetch-ort.sh";

/// Why ONNX Runtime or a model could not be made ready.
#[derive(Debug, Clone, thiserror::Error)]
pub enum RuntimeError {
    #[error(
        "ONNX Runtime library not found (looked in: {}). Run `{SETUP_SCRIPT}` from the repository \
         root to fetch it, or set ORT_DYLIB_PATH to a libonnxruntime.so of version 1.31 or newer",
        .searched.join(", ")
    )]
    /// No ONNX Runtime library was found.
    LibraryNotFound {
        /// Where it was looked for.
        searched: Vec<String>,
    },
    /// `reason` is the Debug form of ort's error: only it carries the loader's message.
    #[error("cannot load ONNX Runtime from {path}: {reason}")]
    LibraryLoad {
        /// The library.
        path: String,
        /// Why (see above).
        reason: String,
    },
    #[error("cannot create the ONNX Runtime environment")]
    /// The ONNX Runtime environment could not be made.
    Environment(#[source] Arc<ort::Error>),
    #[error("cannot load model {path}")]
    /// A graph could not be loaded.
    Model {
        /// The `.onnx` file.
        path: String,
        /// ONNX Runtime's error.
        source: Arc<ort::Error>,
    },
}

/// How sessions are configured. Graph optimisation is always level 3 (NCHWc layouts were ~30%
/// faster on convolutions here), inter-op parallelism 1, spinning off (spinning steals the
/// other core from producers on a 2-core machine).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionOptions {
    /// Intra-op threads. Always explicit: left at 0, ORT pins a worker to CPU 1 even under taskset.
    pub intra_threads: usize,
}

impl Default for SessionOptions {
    fn default() -> Self {
        Self { intra_threads: 2 }
    }
}

/// Where the library is looked for, in order: `$ORT_DYLIB_PATH`, next to the executable, the
/// repository's `.ort/lib` (as built), then the dynamic loader's own search path.
pub fn library_candidates() -> Vec<PathBuf> {
    let mut candidates = Vec::new();
    if let Some(path) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        candidates.push(PathBuf::from(path));
    }
    if let Some(dir) = std::env::current_exe().ok().and_then(|exe| exe.parent().map(Path::to_path_buf)) {
        candidates.push(dir.join(LIBRARY_NAME));
    }
    candidates.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.ort/lib").join(LIBRARY_NAME));
    candidates
}

/// The library to load: `$ORT_DYLIB_PATH` when set (it must exist: an explicit choice is never
/// silently replaced), else the first candidate that exists, else `None` (try the loader path).
pub fn find_library() -> Result<Option<PathBuf>, RuntimeError> {
    if let Some(path) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()).map(PathBuf::from) {
        return match path.is_file() {
            true => Ok(Some(path)),
            false => Err(RuntimeError::LibraryNotFound {
                searched: vec![format!("ORT_DYLIB_PATH={}", path.display())],
            }),
        };
    }
    Ok(library_candidates().into_iter().find(|p| p.is_file()))
}

static ENVIRONMENT: OnceLock<Result<Environment, RuntimeError>> = OnceLock::new();

/// The process-wide ONNX Runtime environment, loaded and built on first use.
pub fn environment() -> Result<&'static Environment, RuntimeError> {
    ENVIRONMENT.get_or_init(build_environment).as_ref().map_err(Clone::clone)
}

fn build_environment() -> Result<Environment, RuntimeError> {
    let builder = match find_library()? {
        Some(path) => ort::init_from(&path).map_err(|e| RuntimeError::LibraryLoad {
            path: path.display().to_string(),
            // The Debug form carries the loader's real message (dlerror).
            reason: format!("{e:?}"),
        })?,
        // Last resort: the loader's search path (LD_LIBRARY_PATH, ld.so.cache).
        None => ort::init_from(LIBRARY_NAME).map_err(|_| {
            let mut searched: Vec<String> =
                library_candidates().iter().map(|p| p.display().to_string()).collect();
            searched.push(format!("{LIBRARY_NAME} on the loader path"));
            RuntimeError::LibraryNotFound { searched }
        })?,
    };
    builder.with_name("graft").build().map_err(|e| RuntimeError::Environment(Arc::new(e)))
}

/// Loads one ONNX graph into a session configured by `options`.
pub fn load_session(model: &Path, options: SessionOptions) -> Result<Session, RuntimeError> {
    let env = environment()?;
    Session::builder(env)
        .map_err(model_error(model))?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(model_error(model))?
        .with_intra_threads(options.intra_threads.max(1))
        .map_err(model_error(model))?
        .with_inter_threads(1)
        .map_err(model_error(model))?
        .with_intra_op_spinning(false)
        .map_err(model_error(model))?
        .with_config_entry("session.inter_op.allow_spinning", "0")
        .map_err(model_error(model))?
        .with_config_entry("session.set_denormal_as_zero", "1")
        .map_err(model_error(model))?
        .commit_from_file(model)
        .map_err(model_error(model))
}

/// A model-loading error; the builder steps fail with the builder attached
/// (`Error<SessionBuilder>`), which is dropped.
fn model_error<R>(model: &Path) -> impl Fn(ort::Error<R>) -> RuntimeError + '_
where
    ort::Error: From<ort::Error<R>>,
{
    move |e| RuntimeError::Model { path: model.display().to_string(), source: Arc::new(ort::Error::from(e)) }
}
