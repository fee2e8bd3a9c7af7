//! `graftd`: the graft daemon and its tools.

mod wire_layout;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use graft_engine::runtime;
use graft_engine::{Engine, EngineConfig, SessionOptions};
use graftd::daemon;
use graftd::daemon::config::GraftdConfig;
use graftd::daemon::Daemon;
use std::io::IsTerminal;
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "graftd", version, about = "LiDAR-guided anytime stereo depth daemon")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the daemon: subscribe to camera and LiDAR frames, publish anytime disparity.
    Run {
        /// graftd.toml; every field has a default (see `graftd print-config`).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Override `service.prefix`.
        #[arg(long)]
        prefix: Option<String>,
        /// Override `service.shm_prefix` (the iceoryx2 domain).
        #[arg(long)]
        shm_prefix: Option<String>,
        /// Override `engine.model_dir`.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Override `deadline.budget_ms`.
        #[arg(long)]
        budget_ms: Option<f64>,
        /// Override `engine.guidance` (none, naive, ipbasic, neural).
        #[arg(long)]
        guidance: Option<graft_schemas::Guidance>,
        /// Exit after publishing this many results.
        #[arg(long)]
        max_frames: Option<u64>,
    },
    /// Run one stereo pair (+ LiDAR scan) through the engine and write the disparity.
    Infer(InferArgs),
    /// Score the engine's accuracy on a dataset, swept over guidance, sparsity, iterations
    /// and time budgets; writes a Markdown table, JSON and anytime-curve PNGs.
    Eval(Box<EvalArgs>),
    /// Print the effective configuration (defaults merged with --config) as TOML.
    PrintConfig {
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Print the wire types' sizes, alignments, field offsets and iceoryx2 type names, the
    /// limits and the transport settings as JSON (client/python's mirrors are tested on it).
    PrintWireLayout,
    /// Load ONNX Runtime (and optionally one model) and report where it came from; with
    /// --fit, also load the engine as `graftd run` would, measure the network on this
    /// machine and say whether it fits the budget.
    CheckRuntime {
        /// An ONNX file to load and describe.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Intra-op threads for the session.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Measure the configured engine and report whether the network fits the budget.
        #[arg(long)]
        fit: bool,
        /// graftd.toml for --fit (defaults otherwise).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Budget for --fit (default: the config's deadline.budget_ms).
        #[arg(long)]
        budget_ms: Option<f64>,
    },
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    match Cli::parse().command {
        Command::CheckRuntime { model, threads, fit, config, budget_ms } => {
            check_runtime(model, threads)?;
            if fit {
                check_fit(config, budget_ms)?;
            }
            Ok(())
        }
        Command::Run { config, prefix, shm_prefix, model, budget_ms, guidance, max_frames } => {
            let mut config = load_config(config)?;
            if let Some(prefix) = prefix {
                config.service.prefix = prefix;
            }
            if shm_prefix.is_some() {
                config.service.shm_prefix = shm_prefix;
            }
            if let Some(model) = model {
                config.engine.model_dir = model;
            }
            if let Some(budget) = budget_ms {
                config.deadline.budget_ms = budget;
            }
            if let Some(guidance) = guidance {
                config.engine.guidance = guidance;
            }
            let daemon = Daemon::new(config).context("graftd cannot start")?.with_max_frames(max_frames);
            let exit = daemon.run()?;
            tracing::info!(?exit, "graftd stopped");
            Ok(())
        }
        Command::Infer(args) => infer(args),
        Command::Eval(args) => eval(*args),
        Command::PrintWireLayout => {
            print!("{}", wire_layout::json());
            Ok(())
        }
        Command::PrintConfig { config } => {
            print!("{}", toml::to_string(&load_config(config)?)?);
            Ok(())
        }
    }
}

fn load_config(path: Option<PathBuf>) -> Result<GraftdConfig> {
    match path {
        Some(path) => Ok(GraftdConfig::from_file(&path)?),
        None => Ok(GraftdConfig::default()),
    }
}

fn check_runtime(model: Option<PathBuf>, threads: usize) -> Result<()> {
    runtime::environment().context("ONNX Runtime is not usable")?;
    let library = runtime::find_library()?.map(|p| p.display().to_string());
    println!("onnxruntime: loaded from {}", library.as_deref().unwrap_or(runtime::LIBRARY_NAME));
    if let Some(model) = model {
        let session = runtime::load_session(&model, SessionOptions { intra_threads: threads })?;
        for input in session.inputs() {
            println!("input  {}: {:?}", input.name(), input.dtype());
        }
        for output in session.outputs() {
            println!("output {}: {:?}", output.name(), output.dtype());
        }
    }
    Ok(())
}

/// `check-runtime --fit`: the engine as `graftd run` loads it, warmed up at its warm-up size
/// (KITTI size when that is 0x0), and the planner's verdict for the budget.
fn check_fit(config: Option<PathBuf>, budget_ms: Option<f64>) -> Result<()> {
    let config = load_config(config)?;
    let budget_ms = budget_ms.unwrap_or(config.deadline.budget_ms);
    let mut engine = graft_engine::engine::Engine::new(config.engine.clone()).context("engine")?;
    let [w, h] = daemon::warm_up_or_kitti(config.engine.warm_up_size);
    engine.warm_up_for(w, h).context("warm-up")?;
    let budget = std::time::Duration::from_secs_f64(budget_ms.max(0.0) / 1e3);
    let fit = engine.network_fit(budget, daemon::BEFORE_NETWORK).context("nothing was measured")?;
    println!("network {} at {w}x{h}: {fit}", engine.spec().name);
    Ok(())
}

#[derive(clap::Args)]
struct InferArgs {
    #[arg(long)]
    left: PathBuf,
    #[arg(long)]
    right: PathBuf,
    /// KITTI velodyne .bin (float32 x, y, z, reflectance); without it the pair runs unguided.
    #[arg(long)]
    velodyne: Option<PathBuf>,
    /// KITTI object-format calib .txt (needed with --velodyne, and for depth).
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Keep this many random visible points of the scan (0 = all): the paper's sparse setting.
    #[arg(long, default_value_t = 300)]
    points: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Refine until this budget (from the start of refinement) runs out.
    #[arg(long, conflicts_with = "iters")]
    budget_ms: Option<f64>,
    /// Run exactly this many iterations (no deadline).
    #[arg(long)]
    iters: Option<u32>,
    /// The full-resolution match after upsampling: semi_global, census or off.
    #[arg(long, default_value = "semi_global")]
    local_match: graft_engine::LocalMatchMethod,
    /// Whether the LiDAR points judge the match per frame: lidar or off.
    #[arg(long, default_value = "lidar")]
    arbitration: graft_engine::Arbitration,
    /// Guidance: none, naive, ipbasic or neural.
    #[arg(long, default_value = "ipbasic")]
    guidance: graft_schemas::Guidance,
    #[arg(long)]
    model: Option<PathBuf>,
    /// Neural pre-fill directory, for `--guidance neural` (default: models/prefill).
    #[arg(long)]
    prefill_model: Option<PathBuf>,
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Run the frame this many times and print each stage's median and 90th percentile
    /// (the per-stage cost table of the README).
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Output KITTI disparity PNG (uint16, value/256); a colourised `<out>.color.png` beside it.
    #[arg(long)]
    out: PathBuf,
    /// Also write the disparity exactly: raw little-endian float32, row-major, width × height
    /// (the PNG keeps 1/256 px; tests compare other paths against this one).
    #[arg(long)]
    raw_out: Option<PathBuf>,
    /// Also write the answer's confidence (P(|error| <= 1 px) per pixel, when the model has a
    /// confidence.json): this 16-bit PNG (value = confidence × 65535) and the raw little-endian
    /// float32 map beside it (the same name, extension `.f32`).
    #[arg(long)]
    confidence_out: Option<PathBuf>,
}

fn infer(args: InferArgs) -> Result<()> {
    use graft_schemas::{CameraId, FrameLayout, PixelEncoding, StereoCalibration};
    use std::time::{Duration, Instant};

    let load_rgb = |path: &PathBuf| -> Result<image::RgbImage> {
        Ok(image::open(path).with_context(|| format!("cannot read {}", path.display()))?.into_rgb8())
    };
    let (left, right) = (load_rgb(&args.left)?, load_rgb(&args.right)?);
    let calib = args.calib.as_ref().map(StereoCalibration::from_kitti_object_file).transpose()?;
    let (w, h) = left.dimensions();
    let scan = match (&args.velodyne, &calib) {
        (Some(path), Some(c)) => {
            let all = graft_dataset::read_velodyne(path)?;
            let kept = graft_engine::projection::sample_visible_points(
                &all,
                c,
                w as usize,
                h as usize,
                args.points,
                args.seed,
            );
            println!("lidar: {} points in the scan, {} used", all.len(), kept.len());
            Some(kept)
        }
        (Some(_), None) => anyhow::bail!("--velodyne needs --calib"),
        _ => None,
    };
    let mut config = EngineConfig {
        intra_threads: args.threads,
        guidance: args.guidance,
        warm_up_size: [w, h],
        ..Default::default()
    };
    if let Some(model) = args.model {
        config.model_dir = model;
    }
    if let Some(dir) = args.prefill_model {
        config.prefill_model = dir;
    }
    if let Some(iters) = args.iters {
        config.policy.max_iters = Some(iters);
    }
    config.local_match.method = args.local_match;
    config.local_match.arbitration = args.arbitration;
    let budget = match (args.budget_ms, args.iters) {
        (Some(ms), _) => Duration::from_secs_f64(ms / 1e3),
        (None, Some(_)) => Duration::from_secs(3600),
        (None, None) => Duration::from_millis(100),
    };
    let mut engine = Engine::new(config)?;
    engine.warm_up_for(w, h)?;
    engine.set_calibration(calib.as_ref())?;
    let layout = |camera| FrameLayout::packed(camera, PixelEncoding::Rgb8, w, h);
    let (ll, rl) = (layout(CameraId::Left), layout(CameraId::Right));
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let mut runs: Vec<[f64; 8]> = Vec::with_capacity(args.repeat.max(1));
    let mut iterations = Vec::with_capacity(args.repeat.max(1));
    let mut disparity = vec![0.0; w as usize * h as usize];
    let mut confidence = vec![0.0; w as usize * h as usize];
    let want_confidence = args.confidence_out.is_some();
    if want_confidence && engine.confidence_model().is_none() {
        anyhow::bail!(
            "--confidence-out: the model in {} has no confidence.json (graftd eval --fit-confidence \
             writes one)",
            engine.config().model_dir.display()
        );
    }
    for run in 0..args.repeat.max(1) {
        let start = Instant::now();
        let load =
            engine.load_frame((&ll, left.as_raw()), (&rl, right.as_raw()), scan.as_deref(), args.guidance)?;
        let conf = want_confidence.then_some(&mut confidence[..]);
        let refined = engine.refine_with(Instant::now() + budget, &mut disparity, conf)?;
        let total = start.elapsed();
        let stages = [
            load.preprocess,
            load.projection_time,
            load.prefill_time + refined.deferred_prefill,
            refined.encoder,
            refined.iterations_time,
            refined.upsample,
            refined.local_match,
            total,
        ];
        runs.push(stages.map(ms));
        iterations.push(refined.iterations);
        if run == 0 {
            println!(
                "{}x{}: guidance {:?}, {} iterations ({:?}); preprocess {:.1} ms, projection {:.1} ms, \
                 prefill {:.1} ms, encoder {:.1} ms, iterations {:.1} ms, upsample {:.1} ms, \
                 local match {:.1} ms, total {:.1} ms",
                w,
                h,
                load.guidance.map(|g| g.name()).unwrap_or("none"),
                refined.iterations,
                refined.stop,
                ms(load.preprocess),
                ms(load.projection_time),
                ms(load.prefill_time + refined.deferred_prefill),
                ms(refined.encoder),
                ms(refined.iterations_time),
                ms(refined.upsample),
                ms(refined.local_match),
                ms(total)
            );
        }
    }
    if runs.len() > 1 {
        print_stage_table(&runs, &iterations);
    }
    graft_dataset::write_png16_values(&args.out, &disparity, w, h)?;
    if let Some(raw) = &args.raw_out {
        let bytes: Vec<u8> = disparity.iter().flat_map(|d| d.to_le_bytes()).collect();
        std::fs::write(raw, bytes).with_context(|| format!("cannot write {}", raw.display()))?;
        println!("wrote {}", raw.display());
    }
    if let Some(png) = &args.confidence_out {
        // The PNG encoder stores value × 256: scale so that 1.0 becomes 65535.
        let scaled: Vec<f32> = confidence.iter().map(|c| c * (65535.0 / 256.0)).collect();
        graft_dataset::write_png16_values(png, &scaled, w, h)?;
        let raw = png.with_extension("f32");
        let bytes: Vec<u8> = confidence.iter().flat_map(|c| c.to_le_bytes()).collect();
        std::fs::write(&raw, bytes).with_context(|| format!("cannot write {}", raw.display()))?;
        let mean = confidence.iter().map(|&c| c as f64).sum::<f64>() / confidence.len().max(1) as f64;
        println!("wrote {} and {} (mean confidence {mean:.3})", png.display(), raw.display());
    }
    let color = args.out.with_extension("color.png");
    graft_dataset::viz::save_png(&color, &graft_dataset::viz::colorize_disparity(&disparity, w, h, 96.0))?;
    println!("wrote {} and {}", args.out.display(), color.display());
    Ok(())
}

/// Median and 90th percentile of each stage over repeated runs of one frame.
fn print_stage_table(runs: &[[f64; 8]], iterations: &[u32]) {
    const NAMES: [&str; 8] =
        ["preprocess", "projection", "pre-fill", "encoder", "iterations", "upsample", "local match", "total"];
    let quantile = |mut v: Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    };
    let mut iters: Vec<u32> = iterations.to_vec();
    iters.sort_unstable();
    println!("\n{} runs, median iterations {}", runs.len(), iters[iters.len() / 2]);
    println!("| stage | median ms | p90 ms |\n|---|---:|---:|");
    for (i, name) in NAMES.iter().enumerate() {
        let column: Vec<f64> = runs.iter().map(|r| r[i]).collect();
        println!("| {name} | {:.2} | {:.2} |", quantile(column.clone(), 0.5), quantile(column, 0.9));
    }
}

/// Dataset formats (`--format`; detected from the folders when left out):
///
///   sim           graft-sim output: image_2/, image_3/, calib/, disp_occ_0/ (ground truth),
///                 velodyne/ (+ velodyne_ring/), sparse_uniform_N/ and sparse_beams_N/ (the
///                 guidance; graft-sim's sparsifier is run on the fly when a folder is missing)
///   kitti-object  KITTI object layout: image_2/, image_3/, velodyne/, calib/; guided with N
///                 random visible scan points (or N beams) and scored on the rest of the
///                 projected scan (up to 100 m)
///   kitti-2015    KITTI 2015 stereo: image_2/ and image_3/ NNNNNN_10.png, disp_occ_0/,
///                 calib_cam_to_cam/NNNNNN.txt (or object-format calib/); guided with N
///                 ground-truth pixels (the paper's uniform setting); no beams
///   kitti-dc      depth completion, simplified to one folder with the same names in
///                 image_2/, image_3/, velodyne_raw/ and groundtruth/ (uint16 PNG depth,
///                 value/256 m) and calib/ (object format); guided with N random pixels of
///                 velodyne_raw; no beams
///
/// Metrics (as models/evaluate.py): valid pixels 0 < GT < 192 px; Bad1/Bad2 % with error
/// above 1 / 2 px; EPE px; depth MAE/RMSE mm over valid pixels with true depth up to 80 m,
/// predicted disparity clamped to at least 0.5 px; also split by true depth 0-30 m and
/// 30-100 m; mean over frames. --iters 0 scores the IP-Basic pre-fill alone.
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
struct EvalArgs {
    /// Dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    /// sim, kitti-object, kitti-2015 or kitti-dc (default: detected).
    #[arg(long)]
    format: Option<graft_eval::dataset::Format>,
    /// Uniform point counts.
    #[arg(long, value_delimiter = ',', default_value = "300,1000,3000")]
    points: Vec<usize>,
    /// Beam counts (default 4,8,16 where the format has a LiDAR scan; empty list: none).
    #[arg(long, value_delimiter = ',', num_args = 0..)]
    beams: Option<Vec<usize>>,
    /// Iteration counts to score (0: the pre-fill alone).
    #[arg(long, value_delimiter = ',', default_value = "0,1,2,4,8,16,32")]
    iters: Vec<u32>,
    /// Time budgets to score, ms from the start of refinement (the deadline loop).
    #[arg(long, value_delimiter = ',')]
    budget_ms: Vec<f64>,
    /// Most iterations a budget run may take (default: the model's cap, as graftd runs it).
    #[arg(long)]
    budget_max_iters: Option<u32>,
    /// none, naive, ipbasic, neural; a bare name runs every sparsity, NAME_N / NAME_beamsN one
    /// (the model card's: none,naive_300,ipbasic).
    #[arg(long, value_delimiter = ',', default_value = "none,naive_300,ipbasic")]
    guidance: Vec<String>,
    /// Seed of the uniform draws (kitti-object, kitti-2015, kitti-dc, sim without sparse_*/).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Exported model directory (default: models/default).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Neural pre-fill directory, for `neural` guidance (default: models/prefill).
    #[arg(long)]
    prefill_model: Option<PathBuf>,
    /// First N frames only.
    #[arg(long)]
    frames: Option<usize>,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// The engine's pixel threads (graftd's `engine.pixel_threads`; default as graftd's).
    #[arg(long)]
    pixel_threads: Option<usize>,
    /// Write the records as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the Markdown table here (it is printed to stdout either way).
    #[arg(long)]
    markdown: Option<PathBuf>,
    /// Write the anytime curves here (PNG); budget sweeps add NAME.budget.png beside it.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Where the loop starts under ipbasic guidance: feature_grid or frame_prefill.
    #[arg(long, default_value = "feature_grid")]
    network_init: graft_engine::NetworkInit,
    /// The full-resolution match after upsampling: semi_global, census or off.
    #[arg(long, default_value = "semi_global")]
    local_match: graft_engine::LocalMatchMethod,
    /// Whether the LiDAR points judge the match per frame: lidar or off.
    #[arg(long, default_value = "lidar")]
    arbitration: graft_engine::Arbitration,
    /// Its search radius (px; default as graftd's `engine.local_match`).
    #[arg(long)]
    local_match_radius: Option<usize>,
    /// Its aggregation window (odd, px).
    #[arg(long)]
    local_match_aggregation: Option<usize>,
    /// Its texture gate (mean |horizontal grey step| of the window, R + G + B units).
    #[arg(long)]
    local_match_min_texture: Option<f32>,
    /// A reference method to score beside graftd: NAME=DIR, DIR holding one KITTI 16-bit
    /// disparity PNG per frame (e.g. models/tools/sgbm_reference.py's); repeatable.
    #[arg(long, value_parser = parse_reference)]
    reference: Vec<(String, PathBuf)>,
    /// Fit the confidence's weights on this sweep's answers and write them here (a model
    /// folder's confidence.json); the sweep's confidence is then not scored.
    #[arg(long)]
    fit_confidence: Option<PathBuf>,
}

fn parse_reference(s: &str) -> Result<(String, PathBuf), String> {
    match s.split_once('=') {
        Some((name, dir)) if !name.is_empty() && !dir.is_empty() => {
            Ok((name.to_string(), PathBuf::from(dir)))
        }
        _ => Err(format!("`{s}` is not NAME=DIR")),
    }
}

fn eval(args: EvalArgs) -> Result<()> {
    use graft_eval::{self as eval, EvalConfig, GuidanceSpec};
    let guidance = args.guidance.iter().map(|g| g.parse::<GuidanceSpec>()).collect::<Result<Vec<_>, _>>()?;
    let mut config = EvalConfig {
        dataset: args.dataset,
        format: args.format,
        points: args.points,
        beams: args.beams,
        iters: args.iters,
        budget_ms: args.budget_ms,
        budget_max_iters: args.budget_max_iters,
        guidance,
        seed: args.seed,
        frames: args.frames,
        threads: args.threads,
        pixel_threads: args
            .pixel_threads
            .unwrap_or(graft_engine::engine::EngineConfig::default().pixel_threads),
        progress: true,
        network_init: args.network_init,
        local_match: {
            let d = graft_engine::LocalMatchConfig::default();
            graft_engine::LocalMatchConfig {
                method: args.local_match,
                radius: args.local_match_radius.unwrap_or(d.radius),
                aggregation: args.local_match_aggregation.unwrap_or(d.aggregation),
                min_texture: args.local_match_min_texture.unwrap_or(d.min_texture),
                arbitration: args.arbitration,
                ..d
            }
        },
        references: args.reference,
        fit_confidence: args.fit_confidence.is_some(),
        ..Default::default()
    };
    if let Some(model) = args.model {
        config.model_dir = model;
    }
    if let Some(dir) = args.prefill_model {
        config.prefill_model = dir;
    }
    let report = eval::run(&config).context("evaluation failed")?;
    if let (Some(path), Some(fit)) = (&args.fit_confidence, &report.confidence_fit) {
        std::fs::write(path, fit.to_json()).with_context(|| format!("cannot write {}", path.display()))?;
        eprintln!("wrote {} ({})", path.display(), fit.fitted_on);
    }
    let md = report.markdown();
    print!("{md}");
    if let Some(path) = &args.markdown {
        std::fs::write(path, &md).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(path) = &args.json {
        std::fs::write(path, report.to_json()).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(path) = &args.plot {
        for p in eval::plot::write_plots(&report, path)? {
            eprintln!("wrote {}", p.display());
        }
    }
    eprintln!("{} frames in {:.1} s", report.frames, report.seconds);
    Ok(())
}
